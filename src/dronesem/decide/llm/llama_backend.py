"""llama.cpp in process (llama-cpp-python), GGUF weights.

The prompt is ``static + J_k + chat suffix``. The static part (instructions and
the worked example) is evaluated once at load; each decision keeps the model's
KV cache up to the longest prefix it shares with the previous prompt and
evaluates only the rest, so a decision pays for J_k and the answer.

Three ways to constrain the answer to ``{"output":{"vx":..,"vy":..,"vz":..,"yaw":..}}``:

- ``levels`` (default): the model writes four digit tokens, one level per
  value (``decide.output.LEVELS``, RT-2's action tokens per axis); the first
  comes from the prompt's own logits and each other one costs a single-token
  model call, 3 in all. The backend turns the digits into the paper's JSON.
- ``forced``: the keys and punctuation are written by this code; the
  model only chooses the characters of the numbers, one token at a time, with
  every token that cannot continue a number (``-?d.d{1,max_decimals}``) masked
  out, and the integer digit kept within ``limits`` (|vx| <= 0.5 leaves only
  ``0``). A character with a single allowed token needs no model call: it is
  queued and evaluated in one batch with the next chosen one, so a number costs
  about two model calls instead of one per character, and 33 for the whole
  object unconstrained. Needs single-character digit, minus and dot tokens
  (checked at load).
- ``grammar``: llama.cpp's own GBNF sampler over the whole object (output.GBNF);
  used when ``llm.constrain: grammar`` or when the vocabulary does not allow
  ``forced``.

A LoRA adapter in llama.cpp's GGUF format (``llm.lora``, e.g. the fine-tuned
one that scripts/finetune_llm.py exports) is applied on top of the model. A
missing or unreadable adapter is one error line naming the file, and the
base model decides alone (``describe()`` says so in ``lora_error``).
"""

from __future__ import annotations

import ctypes
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np

from ..output import GBNF, KEYS, LEVELS, PREFIX, decimals_per_key, from_levels, json_text
from . import prompt as prompt_mod
from .base import BackendError, LlmBackend, LlmReply

log = logging.getLogger("dronesem.llm")

SENTINEL = "\u0000J_K\u0000"
CHATML = (
    "{% for message in messages %}{{'<|im_start|>' + message['role'] + '\n' + message['content']"
    " + '<|im_end|>' + '\n'}}{% endfor %}{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)
# The text between the numbers, after each key's number.
LITERALS = tuple(f',"{k}":' for k in KEYS[1:]) + ("}}",)
CONSTRAINS = tuple(prompt_mod.ANSWER_OF_CONSTRAIN)


def llm_cache_dir(config: dict) -> Path:
    """Where re-quantized models are kept: ``llm.cache_dir``."""
    from ...config import resolve_path

    return resolve_path(config["llm"]["cache_dir"])


class LlamaCppBackend(LlmBackend):
    name = "llama"

    def __init__(
        self,
        model_path: str | Path,
        *,
        n_ctx: int = 2048,
        n_threads: int = 2,
        max_tokens: int = 48,
        temperature: float = 0.0,
        constrain: str = "forced",
        example: bool = True,
        seed: int = 0,
        flash_attn: bool = False,
        n_threads_batch: int = 0,
        max_decimals: int | list[int] = 2,
        limits: dict | None = None,
        lora: str | Path | None = None,
        prompt: str = "full",
        input_form: str = "paper",
        levels_value: str = "argmax",
        level_weights: str = "keep",
        memory: str = "none",
        quant: str = "as-is",
        cache_dir: str | Path | None = None,
    ):
        from .requant import check_quant

        self.quant, self.cache_dir = check_quant(quant), Path(cache_dir) if cache_dir else None
        self.quant_error = ""
        self.memory = memory  # llm.memory, checked against the adapter's training data (_format_mismatch)
        if levels_value not in ("argmax", "mean"):
            raise ValueError(f"llm.levels_value must be argmax or mean, got {levels_value!r}")
        self.levels_value = levels_value
        if level_weights not in ("keep", "undo"):
            raise ValueError(f"llm.level_weights must be keep or undo, got {level_weights!r}")
        self.level_weights = level_weights
        self.level_log_weights: dict[str, np.ndarray] | None = None
        if constrain not in CONSTRAINS:
            raise ValueError(f"llm.constrain must be one of {', '.join(CONSTRAINS)}, got {constrain!r}")
        if input_form not in prompt_mod.INPUT_FORMS:
            raise ValueError(f"llm.input must be one of {', '.join(prompt_mod.INPUT_FORMS)}, got {input_form!r}")
        self.input_form = input_form
        self.model_path = Path(model_path)
        self.run_path = self.model_path  # the file llama.cpp loads: model_path, or it re-quantized (llm.quant)
        self.lora_path = Path(lora) if lora else None
        self.lora_error = ""
        self.lora_warning = ""
        if prompt not in prompt_mod.PROMPTS:
            raise ValueError(f"llm.prompt must be one of {', '.join(prompt_mod.PROMPTS)}, got {prompt!r}")
        self.prompt = prompt
        self.n_ctx, self.n_threads = n_ctx, n_threads
        self.max_tokens, self.temperature = max_tokens, temperature
        self.constrain = constrain
        self.example = example
        self.seed = seed
        self.flash_attn = flash_attn
        # Prompt batches are compute-bound and split well over cores; single-token
        # decoding is not, and extra threads only spin-wait there.
        self.n_threads_batch = n_threads_batch or n_threads
        self.max_decimals = list(decimals_per_key(max_decimals))
        self.bounds = None
        if limits is not None:
            b = float(limits["vxy"]), float(limits["vxy"]), float(limits["vz"]), float(limits["yaw"])
            self.bounds = tuple(b)
        self.llm = None
        self.lock = threading.Lock()  # one decision at a time: the KV cache is shared state
        self.static_tokens: list[int] = []
        self.suffix_tokens: list[int] = []
        self.load_ms = 0.0
        self.warm_ms = 0.0

    @classmethod
    def from_config(cls, config: dict) -> "LlamaCppBackend":
        from .locate import resolve_llm_path

        c = config["llm"]
        lora = c.get("lora") or None
        if lora:
            from ...config import resolve_path

            lora = resolve_path(lora)
        return cls(
            resolve_llm_path(config), n_ctx=c["n_ctx"], n_threads=c["n_threads"],
            max_tokens=c["max_tokens"], temperature=c["temperature"], constrain=c["constrain"],
            example=c["example"], flash_attn=c["flash_attn"], n_threads_batch=c["n_threads_batch"],
            max_decimals=c["max_decimals"], limits=config["limits"], lora=lora, prompt=c.get("prompt", "full"),
            input_form=c.get("input", "paper"), levels_value=c.get("levels_value", "argmax"),
            level_weights=c.get("level_weights", "keep"), memory=c.get("memory", "none"),
            quant=c.get("quant", "as-is"), cache_dir=llm_cache_dir(config),
        )

    # --- loading ---------------------------------------------------------------------------------
    def load(self) -> None:
        # Before libgomp starts: idle OpenMP threads sleep instead of spinning. With
        # n_threads_batch 2 on a loaded 2-core machine a spinning thread steals the
        # core the other one waits for (a 1 s decision measured at 6 s).
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        from llama_cpp import Llama, LlamaGrammar

        if not self.model_path.is_file():
            raise BackendError(f"LLM weights not found: {self.model_path}; set llm.model to a GGUF file")
        self.run_path = self._requantized()
        t0 = time.perf_counter()
        kw = dict(model_path=str(self.run_path), n_ctx=self.n_ctx, n_threads=self.n_threads,
                  n_threads_batch=self.n_threads_batch, seed=self.seed, verbose=False, flash_attn=self.flash_attn)
        lora = self._check_lora()
        try:
            try:
                self.llm = Llama(**kw, **({"lora_path": str(lora)} if lora else {}))
            except RuntimeError as e:
                if not lora or "LoRA" not in str(e):
                    raise
                self._lora_failed(f"llama.cpp cannot apply it ({e})")
                self.llm = Llama(**kw)
        except (ValueError, RuntimeError) as e:
            raise BackendError(f"llama.cpp cannot load {self.model_path.name}: {e}") from None
        self.load_ms = (time.perf_counter() - t0) * 1000
        self.grammar = LlamaGrammar.from_string(GBNF, verbose=False)
        self._split_prompt()
        if self.constrain == "levels" and not self._prepare_forced():
            raise BackendError(f"the vocabulary of {self.model_path.name} has no single-digit tokens for "
                               "llm.constrain: levels; set llm.constrain: grammar")
        if self.constrain == "forced" and not self._prepare_forced():
            log.warning("the vocabulary of %s has no single-character digits; using the GBNF grammar",
                        self.model_path.name)
            self.constrain = "grammar"
        t0 = time.perf_counter()
        self._sync(self.static_tokens)
        self.warm_ms = (time.perf_counter() - t0) * 1000
        log.info("LLM %s (%s) loaded in %.0f ms; %d static prompt tokens cached in %.0f ms (%s)",
                 self.model_path.name, self.quant_in_use, self.load_ms, len(self.static_tokens),
                 self.warm_ms, self.constrain)

    @property
    def quant_in_use(self) -> str:
        """llm.quant, or "as-is" when the model runs unconverted (as-is asked, or the conversion failed)."""
        return self.quant if self.run_path != self.model_path else "as-is"

    def _requantized(self) -> Path:
        """The file to load: the model re-quantized to ``llm.quant`` (made once,
        requant.py), or the model itself when that fails (one error line)."""
        from .requant import RequantError, requantized

        if self.quant == "as-is" or self.cache_dir is None:
            return self.model_path
        try:
            return requantized(self.model_path, self.quant, self.cache_dir)
        except RequantError as e:
            self.quant_error = str(e)
            log.error("llm.quant %s: %s; the model runs as it is", self.quant, e)
            return self.model_path

    def _check_lora(self) -> Path | None:
        """The adapter to apply, or None (none set, or it is missing or no
        LoRA GGUF: said in one error line, and the base model is used)."""
        p = self.lora_path
        if p is None:
            return None
        if not p.is_file():
            return self._lora_failed("no such file")
        try:
            from gguf import GGUFReader

            from .gguf_meta import gguf_field

            kind = gguf_field(GGUFReader(str(p)), "general.type")
        except Exception as e:  # truncated, not GGUF at all, ...
            return self._lora_failed(f"not a readable GGUF file ({type(e).__name__}: {str(e)[:80]})")
        if kind != "adapter":
            return self._lora_failed(f"not a LoRA adapter (general.type {kind or 'missing'!r})")
        why = self._lora_mismatch(p)
        if why:  # llama.cpp crashes on an adapter of another model: refuse it here
            return self._lora_failed(f"made for another model ({why})")
        recipe = self._recipe(p)
        self.lora_warning = self._format_mismatch(p, recipe) if recipe is not None else ""
        if self.lora_warning:
            log.warning("%s", self.lora_warning)
        if self.level_weights == "undo":
            self.level_log_weights = self._level_log_weights(p, recipe or {})
        return p

    @staticmethod
    def _recipe(adapter: Path) -> dict | None:
        """The ``recipe`` of the adapter's report (``<adapter>.json``,
        scripts/finetune_llm.py), or None without a readable one."""
        import json

        try:
            recipe = json.loads(adapter.with_suffix(".json").read_text()).get("recipe", {})
        except (OSError, ValueError, AttributeError):
            return None
        return recipe if isinstance(recipe, dict) else None

    def _level_log_weights(self, adapter: Path, recipe: dict) -> dict[str, np.ndarray] | None:
        """``llm.level_weights: undo``: the log of the class weights the adapter
        was trained with, per key, to subtract from its level logits (a weighted
        fit's scores lean toward the rare levels by exactly these factors)."""
        w = recipe.get("level_weights")
        try:
            out = {k: np.log(np.asarray(w[k], dtype=np.float64)) for k in KEYS}
            if all(len(out[k]) == len(LEVELS[k]) and np.isfinite(out[k]).all() for k in KEYS):
                return out
        except (TypeError, KeyError, ValueError):
            pass
        log.warning("llm.level_weights: undo, but the report of %s holds no level weights; the levels are "
                    "scored as the model gives them", adapter.name)
        return None

    def _format_mismatch(self, adapter: Path, recipe: dict) -> str:
        """'' when the adapter's report says it was trained on this prompt,
        J_k form and answer; else one line saying how not."""
        answer = recipe.get("answer", "json")
        trained = {"llm.prompt": recipe.get("prompt", "short"), "llm.input": recipe.get("input", "paper"),
                   "llm.constrain": prompt_mod.constrain_for(answer) if answer in prompt_mod.ANSWERS else answer,
                   "llm.memory": recipe.get("memory", "none")}
        here = {"llm.prompt": self.prompt, "llm.input": self.input_form,
                "llm.constrain": prompt_mod.constrain_for(prompt_mod.ANSWER_OF_CONSTRAIN[self.constrain]),
                "llm.memory": self.memory}
        off = [f"{k} {trained[k]} (set: {here[k]})" for k in trained if trained[k] != here[k]]
        if not off:
            return ""
        return (f"LLM adapter {adapter.name} was trained with " + ", ".join(off)
                + "; its answers will be poor: set those keys or another llm.lora")

    def _lora_mismatch(self, adapter: Path) -> str:
        """'' when every A/B pair of the adapter fits a tensor of the model, else what does not."""
        from gguf import GGUFReader

        model = {t.name: [int(v) for v in t.shape] for t in GGUFReader(str(self.model_path)).tensors}
        lora = {t.name: [int(v) for v in t.shape] for t in GGUFReader(str(adapter)).tensors}
        for name, a in lora.items():
            if not name.endswith(".lora_a"):
                continue
            base = name[: -len(".lora_a")]
            b, m = lora.get(base + ".lora_b"), model.get(base)
            if m is None:
                return f"the model has no tensor {base}"
            if b is None or len(a) != 2 or len(b) != 2 or a[0] != m[0] or b[1] != m[1] or a[1] != b[0]:
                return f"{base}: adapter {a} x {b}, model {m}"
        return ""

    def _lora_failed(self, why: str) -> None:
        self.lora_error = f"LLM adapter {self.lora_path}: {why}; using the base model {self.model_path.name}"
        log.error("%s", self.lora_error)
        return None

    def _template(self) -> str:
        tpl = (self.llm.metadata or {}).get("tokenizer.chat_template") or ""
        return tpl or CHATML

    def _split_prompt(self) -> None:
        from llama_cpp.llama_chat_format import Jinja2ChatFormatter

        llm = self.llm
        eos = llm.detokenize([llm.token_eos()]).decode("utf-8", "ignore") if llm.token_eos() >= 0 else ""
        bos = llm.detokenize([llm.token_bos()]).decode("utf-8", "ignore") if llm.token_bos() >= 0 else ""
        fmt = Jinja2ChatFormatter(self._template(), eos_token=eos, bos_token=bos)
        text = fmt(messages=prompt_mod.messages(SENTINEL, example=self.example, prompt=self.prompt,
                                                input_form=self.input_form,
                                                answer=prompt_mod.ANSWER_OF_CONSTRAIN[self.constrain])).prompt
        if SENTINEL not in text:
            raise BackendError("the model's chat template drops the user message; set llm.model to another GGUF")
        static, suffix = text.split(SENTINEL, 1)
        # A template that writes the BOS text itself must not get a second BOS.
        add_bos = not (bos and static.startswith(bos))
        self.static_tokens = self._tok(static, special=True, add_bos=add_bos)
        self.suffix_tokens = self._tok(suffix, special=True)
        self.prefix_tokens = self._tok(PREFIX)

    def _tok(self, text: str, special: bool = False, add_bos: bool = False) -> list[int]:
        if not text:
            return []
        return list(self.llm.tokenize(text.encode("utf-8"), add_bos=add_bos, special=special))

    def _prepare_forced(self) -> bool:
        def single(ch: str) -> int | None:
            t = self._tok(ch)
            if len(t) == 1:
                return t[0]
            # SentencePiece vocabularies put a word-start marker before a lone piece.
            if len(t) == 2 and self.llm.detokenize([t[0]]).strip() == b"":
                return t[1]
            return None

        digits = [single(str(d)) for d in range(10)]
        minus, dot = single("-"), single(".")
        if None in digits or minus is None or dot is None:
            return False
        lits = [self._tok_continuation(lit) for lit in LITERALS]
        if any(not t for t in lits):
            return False
        self.digit_ids = np.array(digits, dtype=np.int64)
        self.minus_id, self.dot_id = minus, dot
        self.literal_tokens = lits
        self.char_of = {minus: "-", dot: "."} | {t: str(i) for i, t in enumerate(digits)}
        return True

    def _tok_continuation(self, text: str) -> list[int]:
        """Tokens of text as it continues a sequence (no word-start marker)."""
        t = self._tok(text)
        if t and self.llm.detokenize([t[0]]).strip() == b"" and len(t) > 1 and not text[0].isspace():
            t = t[1:]
        return t

    # --- the KV cache ------------------------------------------------------------------------------
    def _sync(self, tokens: list[int]) -> int:
        """Make the context hold exactly ``tokens``: keep the cached common prefix,
        evaluate the rest. Returns how many tokens were evaluated."""
        llm = self.llm
        have = llm.n_tokens
        n = 0
        if have:
            cached = llm.input_ids[:have]
            m = min(have, len(tokens))
            diff = np.nonzero(cached[:m] != np.asarray(tokens[:m], dtype=cached.dtype))[0]
            n = int(diff[0]) if diff.size else m
        n = min(n, len(tokens) - 1)  # the last token is evaluated again for fresh logits
        if n < have:
            llm._ctx.kv_cache_seq_rm(-1, n, -1)
            llm.n_tokens = n
        rest = tokens[n:]
        if rest:
            llm.eval(rest)
        return len(rest)

    def _logits(self) -> np.ndarray:
        import llama_cpp

        ptr = llama_cpp.llama_get_logits_ith(self.llm.ctx, -1)
        return np.ctypeslib.as_array(ctypes.cast(ptr, ctypes.POINTER(ctypes.c_float)), shape=(self.llm.n_vocab(),))

    # --- decisions ------------------------------------------------------------------------------------
    def prompt_tokens(self, dynamic: str) -> list[int]:
        return self.static_tokens + self._tok(dynamic) + self.suffix_tokens

    def count_tokens(self, text: str) -> int:
        return len(self._tok(text))

    def decide(self, dynamic: str) -> LlmReply:
        if self.llm is None:
            raise BackendError("LLM not loaded")
        with self.lock:
            t0 = time.perf_counter()
            if self.constrain == "levels":
                reply = self._decide_levels(dynamic)
            elif self.constrain == "forced":
                reply = self._decide_forced(dynamic)
            else:
                reply = self._decide_grammar(dynamic)
            reply.ms = (time.perf_counter() - t0) * 1000
            return reply

    def _allowed_forced(self, i: int, state: str, ndec: int) -> list[int]:
        """Tokens that may come next in number ``i``: ``-?d.d{1,max_decimals[i]}``,
        the integer digit at most the limit's (0 under a limit below 1)."""
        digits = self.digit_ids.tolist()
        term = self.literal_tokens[i][0]
        if state in ("start", "sign"):
            top = 9 if self.bounds is None else max(0, min(9, int(self.bounds[i])))
            ints = digits[: top + 1]
            return [self.minus_id, *ints] if state == "start" else ints
        if state == "int":
            return [self.dot_id]  # "0" and "0.0" are the same number; the dot costs no model call
        if ndec == 0:
            return digits
        if ndec < self.max_decimals[i]:
            return [*digits, term]
        return [term]

    def _decide_forced(self, dynamic: str) -> LlmReply:
        tokens = self.prompt_tokens(dynamic) + self.prefix_tokens
        t0 = time.perf_counter()
        evaluated = self._sync(tokens)
        prompt_ms = (time.perf_counter() - t0) * 1000
        text = [PREFIX]
        written = calls = 0
        pending: list[int] = []  # chosen or forced, not yet evaluated: one batch before the next choice
        for i in range(len(KEYS)):
            term = self.literal_tokens[i][0]
            last = i == len(KEYS) - 1
            num, state, ndec = "", "start", 0
            while True:
                allowed = self._allowed_forced(i, state, ndec)
                if len(allowed) == 1:
                    tok = allowed[0]
                else:
                    if pending:
                        self.llm.eval(pending)
                        calls += 1
                        pending = []
                    tok = self._pick(self._logits(), allowed)
                if tok == term:
                    break
                written += 1
                num += self.char_of[tok]
                pending.append(tok)
                if tok == self.minus_id:
                    state = "sign"
                elif tok == self.dot_id:
                    state = "dot"
                elif state in ("start", "sign"):
                    state = "int"
                else:
                    ndec += 1
            text.append(num + LITERALS[i])
            if not last:
                pending += self.literal_tokens[i]
        # Whatever is still pending (the last number's tail) is never evaluated: nothing follows it.
        return LlmReply(
            text="".join(text), ms=0.0, prompt_tokens=len(tokens), evaluated_tokens=evaluated,
            output_tokens=written, extra={"constrain": "forced", "decode_calls": calls,
                                              "prompt_ms": prompt_ms},
        )

    def _pick(self, logits: np.ndarray, ids: list[int]) -> int:
        """The allowed token the model prefers (or samples, above temperature 0)."""
        ids = np.asarray(ids)
        if self.temperature > 0:
            z = logits[ids] / self.temperature
            p = np.exp(z - z.max())
            return int(np.random.choice(ids, p=p / p.sum()))
        return int(ids[int(np.argmax(logits[ids]))])

    def _decide_levels(self, dynamic: str) -> LlmReply:
        """One digit token per value, each chosen among its key's levels
        (output.LEVELS): the first from the prompt's own logits, then one
        single-token model call per value, and no literal between them."""
        tokens = self.prompt_tokens(dynamic)
        t0 = time.perf_counter()
        evaluated = self._sync(tokens)
        prompt_ms = (time.perf_counter() - t0) * 1000
        digits, calls, last, means = "", 0, None, {}
        for k in KEYS:
            if last is not None:
                self.llm.eval([last])
                calls += 1
            allowed = [int(self.digit_ids[int(d)]) for d in LEVELS[k]]
            logits = self._logits()
            if self.level_log_weights is not None:
                logits = logits.copy()
                logits[np.asarray(allowed)] -= self.level_log_weights[k]
            if self.levels_value == "mean":
                # The model's expected value over its levels (its belief, not only its
                # most likely level); the most likely digit is what it reads next.
                z = logits[np.asarray(allowed)]
                p = np.exp(z - z.max())
                p /= p.sum()
                means[k] = round(float(np.dot(p, list(LEVELS[k].values()))), 2)
            last = self._pick(logits, allowed)
            digits += self.char_of[last]
        values = means if self.levels_value == "mean" else from_levels(digits)
        return LlmReply(
            text=json_text(values), ms=0.0, prompt_tokens=len(tokens), evaluated_tokens=evaluated,
            output_tokens=len(digits), extra={"constrain": "levels", "levels": digits, "decode_calls": calls,
                                              "prompt_ms": prompt_ms},
        )

    def _decide_grammar(self, dynamic: str) -> LlmReply:
        tokens = self.prompt_tokens(dynamic)
        evaluated = self._sync(tokens)
        out = self.llm.create_completion(
            prompt=tokens, max_tokens=self.max_tokens, temperature=self.temperature,
            grammar=self.grammar, top_k=1 if self.temperature <= 0 else 40, repeat_penalty=1.0,
        )
        text = out["choices"][0]["text"]
        usage = out.get("usage", {})
        return LlmReply(
            text=text, ms=0.0, prompt_tokens=len(tokens), evaluated_tokens=evaluated,
            output_tokens=int(usage.get("completion_tokens", 0)), extra={"constrain": "grammar"},
        )

    def describe(self) -> dict:
        return {
            "backend": self.name, "path": str(self.model_path), "model": self.model_path.name,
            "quant": self.quant_in_use,
            "quant_error": self.quant_error or None,
            "constrain": self.constrain, "static_tokens": len(self.static_tokens),
            "load_ms": round(self.load_ms), "warm_ms": round(self.warm_ms), "standin": False,
            "prompt": self.prompt, "input": self.input_form,
            "lora": str(self.lora_path) if self.lora_path and not self.lora_error else None,
            "lora_error": self.lora_error or None, "lora_warning": self.lora_warning or None,
            "level_weights_undone": self.level_log_weights is not None,
        }

    def close(self) -> None:
        with self.lock:  # never free the model under a running decision
            if self.llm is not None:
                self.llm.close()
                self.llm = None
