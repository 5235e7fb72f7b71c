"""A llama.cpp LoRA adapter (GGUF, what ``finetune_llm.py --export`` writes)
read back into a trainable peft adapter, so a training stage can start from a
committed adapter when the run folder that made it is gone
(``finetune_llm.py --init models/<adapter>.gguf``).

llama.cpp's converter permutes the rows of ``attn_q`` and ``attn_k`` (and so
of their LoRA B) into its rotary layout; the same inverse permutation
transformers applies to a GGUF's base weights is undone here, so the adapter
sits on the base exactly as in llama.cpp."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..decide.llm.gguf_meta import gguf_field

# llama.cpp tensor name -> the llama module in transformers (self_attn.<proj>).
PROJ = {"attn_q": "q_proj", "attn_k": "k_proj", "attn_v": "v_proj", "attn_output": "o_proj"}
_NAME = re.compile(r"^blk\.(\d+)\.(\w+)\.weight\.lora_([ab])$")


class AdapterError(ValueError):
    """The file is not a LoRA adapter for this base."""


def read_lora_gguf(path: str | Path) -> tuple[dict[str, np.ndarray], float | None]:
    """``({"blk.N.attn_q.lora_a": array, ...}, alpha)`` in float32; A is (r, in), B (out, r);
    alpha None when the file does not say (llama.cpp then scales by 1: alpha = r)."""
    import gguf

    path = Path(path)
    try:
        reader = gguf.GGUFReader(str(path))
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same one-line error
        raise AdapterError(f"{path}: not a readable GGUF ({type(e).__name__}: {e})") from e
    kind = gguf_field(reader, "general.type")
    if kind != "adapter" or gguf_field(reader, "adapter.type") != "lora":
        raise AdapterError(f"{path}: not a llama.cpp LoRA adapter (general.type {kind!r})")
    alpha = gguf_field(reader, "adapter.lora.alpha")
    tensors = {}
    for t in reader.tensors:
        m = _NAME.match(t.name)
        if not m or m.group(2) not in PROJ:
            raise AdapterError(f"{path}: tensor {t.name} is not a LoRA A/B of an attention projection")
        shape = tuple(int(x) for x in reversed(t.shape))
        tensors[f"blk.{m.group(1)}.{m.group(2)}.lora_{m.group(3)}"] = np.asarray(t.data, np.float32).reshape(shape)
    if not tensors:
        raise AdapterError(f"{path}: holds no LoRA tensors")
    return tensors, None if alpha is None else float(alpha)


def _unpermute(rows: np.ndarray, n_head: int) -> np.ndarray:
    """The inverse of llama.cpp's rotary permutation of a projection's output rows."""
    half = rows.shape[0] // n_head // 2
    return rows.reshape(n_head, half, 2, *rows.shape[1:]).swapaxes(1, 2).reshape(rows.shape)


def peft_from_lora_gguf(base, path: str | Path, dropout: float = 0.05):
    """A trainable ``PeftModel`` on ``base`` (a transformers llama) holding the
    adapter of ``path``; raises ``AdapterError`` when it does not fit the base."""
    import torch
    from peft import LoraConfig, get_peft_model, set_peft_model_state_dict

    tensors, alpha = read_lora_gguf(path)
    cfg = base.config
    heads = {"attn_q": cfg.num_attention_heads, "attn_k": getattr(cfg, "num_key_value_heads", None)
             or cfg.num_attention_heads}
    ranks = {a.shape[0] for k, a in tensors.items() if k.endswith("lora_a")}
    if len(ranks) != 1:
        raise AdapterError(f"{path}: its A matrices have different ranks {sorted(ranks)}")
    r = ranks.pop()
    if alpha is None:
        alpha = float(r)
    targets = sorted({PROJ[k.split(".")[2]] for k in tensors})
    state = {}
    for key, arr in tensors.items():
        _, layer, proj, ab = key.split(".")
        if ab == "lora_b" and proj in heads:
            arr = _unpermute(arr, heads[proj])
        name = f"base_model.model.model.layers.{layer}.self_attn.{PROJ[proj]}.lora_{ab[-1].upper()}.weight"
        state[name] = torch.from_numpy(np.array(arr, dtype=np.float32))
    model = get_peft_model(base, LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=targets,
                                            task_type="CAUSAL_LM", bias="none"))
    want = {k for k in model.state_dict() if "lora_" in k}
    have = {k.replace(".weight", ".default.weight") for k in state}
    if want != have:
        raise AdapterError(f"{path}: made for another model ({len(have - want)} of its tensors have no place in the "
                           f"base, {len(want - have)} of the base's LoRA slots are not in it)")
    own = model.state_dict()
    for k, v in state.items():
        if tuple(own[k.replace(".weight", ".default.weight")].shape) != tuple(v.shape):
            raise AdapterError(f"{path}: made for another model ({k}: {tuple(v.shape)}, the base needs "
                               f"{tuple(own[k.replace('.weight', '.default.weight')].shape)})")
    set_peft_model_state_dict(model, state)
    for n, p in model.named_parameters():
        p.requires_grad = "lora_" in n
    return model
