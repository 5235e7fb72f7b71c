"""`dronesem eval llm`: the paper's LLM table on held-out scenes (docs/architecture.md §12).

Each policy answers every scene of the set (``configs/eval/llm_heldout_rule.jsonl``
by default: rule-led flights in the paper's house, J_k built by the pipeline with
the rule policy's state, labels by the rule policy; ``configs/eval/llm_heldout.jsonl``:
labels by the planner in ``evaluation/teacher.py``, the paper's worked example
first with its own label), the way the orchestrator asks it:

- an LLM through ``decide.llm.make_backend(config)``: ``load()`` once, then
  ``decide(J_k text)`` per scene in the file's order (the prompt cache carries
  over from one scene to the next, as between decisions), the text through
  ``decide.output.parse`` (schema and clamps). An answer that does not parse
  counts as wrong on every key; the orchestrator would fly the rule policy's
  command instead (``invalid`` says how often). The time is the backend's own
  ``LlmReply.ms``; ``late`` counts answers past ``orchestrator.llm_timeout_s``.
- the rule policy: ``decide.rule_policy.RulePolicy(config).decide(adjusted,
  objects, config)``, with J_k's clearances and the scene's detections, from a
  fresh state per scene (its first decision: the scenes are independent).

Metrics (per key over vx, vy, vz, yaw, then over scenes):

- **direction accuracy**: the sign of each value, 0 inside the dead band
  (``--dead-band``, 0.05 m/s and 0.05 rad), equals the label's; ``all4`` is
  the share of scenes right on every key;
- **F1**: macro F1 over the three direction classes (-, 0, +) per key, the
  mean over the keys;
- **exact match**: all four values equal the label at the label's precision
  (0.1 m/s, 0.01 rad);
- **partial match**: the share of values within ``--tolerance`` of the label
  (0.1 m/s, 0.1 rad);
- the paper's published definitions: **PM 10 %** (a value within 10 % of the
  label, |p - l| <= 0.1 |l|, so a label of 0 needs a 0) and **EM 10 %** (all
  four within 10 %); **BLEU** (sacrebleu sentence BLEU / 100, its default
  tokenizer and smoothing) and **ROUGE-L** (rouge-score's F-measure) of the
  text ``vx: a, vy: b, vz: c, yaw: d`` against the label's, the mean over scenes;
- **response time**: median, p95 and mean milliseconds per answer.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..decide.output import KEYS
from ..stats import percentile

# The default adapter and the held-out set it was trained for (llm.memory: rule); the
# planner's set is configs/eval/llm_heldout.jsonl, for models/smollm2-135m-nav-lora.gguf.
DEFAULT_SCENES = "configs/eval/llm_heldout_rule.jsonl"
DEFAULT_ADAPTER = "models/smollm2-135m-nav-rule-lora.gguf"
DEAD_BAND = (0.05, 0.05, 0.05, 0.05)
TOLERANCE = (0.1, 0.1, 0.1, 0.1)
DECIMALS = (1, 1, 1, 2)
CLASSES = (-1, 0, 1)
# The paper's table (fine-tuned SmolLM2-360M), for the last row.
PAPER = {"accuracy": 0.68, "f1": 0.65, "bleu": 0.32, "rouge_l": 0.36, "em": 0.14, "pm": 0.59, "mean_ms": 438.0}


@dataclass
class Answers:
    """What one policy answered: per scene the values (None: invalid) and the time."""

    name: str
    values: list[tuple | None] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    evaluated_tokens: list[int] = field(default_factory=list)
    info: dict = field(default_factory=dict)


# --- metrics ----------------------------------------------------------------------------------------
def direction(v: float, band: float) -> int:
    return 0 if abs(v) <= band else (1 if v > 0 else -1)


def macro_f1(true: list[int], pred: list[int | None]) -> float:
    """Macro F1 over CLASSES; a None prediction is wrong for every class."""
    scores = []
    for c in CLASSES:
        tp = sum(1 for t, p in zip(true, pred) if t == c and p == c)
        fp = sum(1 for t, p in zip(true, pred) if t != c and p == c)
        fn = sum(1 for t, p in zip(true, pred) if t == c and p != c)
        if tp + fp + fn == 0:
            continue  # a class neither in the labels nor predicted
        scores.append(2 * tp / (2 * tp + fp + fn))
    return sum(scores) / len(scores) if scores else 0.0


def command_text(values) -> str:
    """The paper's text form of a command, ``vx: a, vy: b, vz: c, yaw: d``."""
    from .sft import number_text

    return ", ".join(f"{k}: {number_text(round(float(v), d))}" for k, v, d in zip(KEYS, values, DECIMALS))


def within_10pct(p: float, label: float) -> bool:
    return abs(round(p, 6) - label) <= 0.1 * abs(label) + 1e-9


def score(labels: list[tuple], answers: Answers, dead_band=DEAD_BAND, tolerance=TOLERANCE,
          timeout_ms: float | None = None) -> dict:
    """The table's row for one policy (see the module docstring)."""
    import sacrebleu
    from rouge_score import rouge_scorer

    n = len(labels)
    preds = answers.values
    acc_k, f1_k, pm_k, pm10_k = [], [], [], []
    for i, _ in enumerate(KEYS):
        true = [direction(lab[i], dead_band[i]) for lab in labels]
        pred = [None if p is None else direction(p[i], dead_band[i]) for p in preds]
        acc_k.append(sum(t == p for t, p in zip(true, pred)) / n)
        f1_k.append(macro_f1(true, pred))
        pm_k.append(sum(p is not None and abs(p[i] - lab[i]) <= tolerance[i] + 1e-9
                        for p, lab in zip(preds, labels)) / n)
        pm10_k.append(sum(p is not None and within_10pct(p[i], lab[i]) for p, lab in zip(preds, labels)) / n)
    all4 = sum(p is not None and all(direction(p[i], dead_band[i]) == direction(lab[i], dead_band[i])
                                     for i in range(4)) for p, lab in zip(preds, labels)) / n
    em = sum(p is not None and all(round(p[i], DECIMALS[i]) == round(lab[i], DECIMALS[i]) for i in range(4))
             for p, lab in zip(preds, labels)) / n
    em10 = sum(p is not None and all(within_10pct(p[i], lab[i]) for i in range(4))
               for p, lab in zip(preds, labels)) / n
    rouge = rouge_scorer.RougeScorer(["rougeL"])
    bleu, rl = [], []
    for p, lab in zip(preds, labels):
        ref = command_text(lab)
        hyp = "" if p is None else command_text(p)
        bleu.append(sacrebleu.sentence_bleu(hyp, [ref]).score / 100.0 if hyp else 0.0)
        rl.append(rouge.score(ref, hyp)["rougeL"].fmeasure if hyp else 0.0)
    ms = answers.ms
    valid = [p for p in preds if p is not None]
    row = {
        "scenes": n,
        "accuracy": sum(acc_k) / 4, "accuracy_per_key": dict(zip(KEYS, acc_k)), "all4": all4,
        "f1": sum(f1_k) / 4, "f1_per_key": dict(zip(KEYS, f1_k)),
        "em": em, "pm": sum(pm_k) / 4, "pm_per_key": dict(zip(KEYS, pm_k)),
        "paper_pm10": sum(pm10_k) / 4, "paper_em10": em10,
        "bleu": sum(bleu) / n, "rouge_l": sum(rl) / n,
        "median_ms": statistics.median(ms) if ms else None, "p95_ms": percentile(ms, 95),
        "mean_ms": statistics.fmean(ms) if ms else None,
        "invalid": (n - len(valid)) / n,
        "distinct_answers": len({tuple(round(v, 2) for v in p) for p in valid}),
    }
    if timeout_ms is not None:
        row["late"] = sum(m > timeout_ms for m in ms) / n if ms else 0.0
    if answers.evaluated_tokens:
        row["median_evaluated_tokens"] = statistics.median(answers.evaluated_tokens)
    return row


# --- policies ---------------------------------------------------------------------------------------
def adjusted_from_input(j_text: str) -> dict[str, int | None]:
    """J_k's clearances (mm after the shield), as the orchestrator's ``j.adjusted``."""
    from ..decide.structured_input import CLEARANCE_KEYS

    data = json.loads(j_text)["response"]["sensor_data"]
    return {side: data.get(key) for side, key in CLEARANCE_KEYS}


def run_rule(scenes: list[dict], config: dict) -> Answers:
    from ..decide.rule_policy import RulePolicy
    from .scenes import ahead_from_record, objects_from_record

    out = Answers("rule policy", info={"policy": "rule"})
    for s in scenes:
        adjusted = adjusted_from_input(s["input"])
        objects = objects_from_record(s.get("objects") or [])
        t0 = time.perf_counter()
        d = RulePolicy(config).decide(adjusted, objects, config, ahead=ahead_from_record(s))
        out.ms.append((time.perf_counter() - t0) * 1000)
        out.values.append(_clamped((d.vx, d.vy, d.vz, d.yaw), config))
        out.texts.append(d.reason)
    return out


def _clamped(v, config) -> tuple:
    from ..decide.output import clamp

    return clamp(*v, config["limits"]).as_tuple()


def is_adapter(path: Path) -> bool:
    """Whether a GGUF file is a LoRA adapter (general.type: adapter)."""
    try:
        from gguf import GGUFReader

        from ..decide.llm.gguf_meta import gguf_field

        return gguf_field(GGUFReader(str(path)), "general.type") == "adapter"
    except Exception:
        return False


def model_config(config: dict, model: str) -> tuple[str, dict]:
    """(name, config) for ``--model``: ``base`` (the configured or packaged
    model, the full prompt, no adapter), ``base:short`` (the same with the
    short prompt: what an adapter adds, measured against its own prompt), a
    LoRA adapter GGUF (on the base model, with the short prompt it was trained
    with) or a model GGUF."""
    from ..config import ConfigError, resolve_path

    cfg = copy.deepcopy(config)
    llm = cfg["llm"]
    if model in ("base", "base:short"):
        llm["lora"], llm["prompt"] = "", "short" if model == "base:short" else "full"
        name = "base SmolLM2-135M" if not llm["model"] else f"base {Path(llm['model']).name}"
        return name + (", short prompt" if model == "base:short" else ""), cfg
    p = resolve_path(model)
    if not p.is_file():
        raise ConfigError(f"--model {model!r}: no such file; give 'base', a GGUF model or a LoRA adapter GGUF")
    if is_adapter(p):
        llm["lora"], llm["prompt"] = str(p), "short"
        return f"fine-tuned ({p.name})", cfg
    llm["model"], llm["lora"], llm["prompt"] = str(p), "", "full"
    return p.name, cfg


def unique_names(runs: list[tuple[str, dict]], models: list[str]) -> list[tuple[str, dict]]:
    """Each run's row name, told apart by the path given when two share a name (two
    adapters of one file name in different folders would share one row)."""
    names = [n for n, _ in runs]
    return [((f"{n} [{m}]" if names.count(n) > 1 else n), c) for (n, c), m in zip(runs, models)]


def run_llm(name: str, scenes: list[dict], config: dict, progress=None) -> Answers:
    from ..decide import output
    from ..decide.llm import make_backend

    from ..decide.structured_input import render_text

    form = config["llm"].get("input", "paper")  # the scene files hold the paper's J_k
    backend = make_backend(config)
    t0 = time.perf_counter()
    backend.load()
    out = Answers(name, info={**backend.describe(), "load_s": round(time.perf_counter() - t0, 1)})
    try:
        for i, s in enumerate(scenes):
            reply = backend.decide(render_text(s["input"], form))
            out.ms.append(reply.ms)
            out.texts.append(reply.text)
            out.evaluated_tokens.append(reply.evaluated_tokens)
            try:
                out.values.append(output.parse(reply.text, config["limits"]).as_tuple())
            except output.OutputError:
                out.values.append(None)
            if progress is not None:
                progress(i + 1, len(scenes))
    finally:
        backend.close()
    return out


# --- the command -----------------------------------------------------------------------------------
def register(sub) -> None:
    from ..cli import add_config_args

    p = sub.add_parser("llm", help="the LLM table on the held-out scenes (base, fine-tuned, rule policy)",
                       description="Score LLMs and the rule policy on held-out J_k scenes with teacher labels: "
                                   "direction accuracy, F1, exact and partial match, the paper's 10 % match, "
                                   "BLEU, ROUGE-L, response time.")
    p.add_argument("--model", action="append", default=[], metavar="M",
                   help="base, base:short (short prompt), a GGUF model or a LoRA adapter GGUF (repeatable); "
                        "default: base and "
                        f"{DEFAULT_ADAPTER} when it exists")
    p.add_argument("--policy", action="append", default=[], choices=["rule"],
                   help="also score the rule policy (on by default when no --model is given)")
    p.add_argument("--scenes", default=DEFAULT_SCENES, metavar="FILE", help="held-out scenes (JSONL)")
    p.add_argument("--limit", type=int, default=0, metavar="N", help="only the first N scenes")
    p.add_argument("--dead-band", type=float, nargs=4, default=list(DEAD_BAND), metavar=("VX", "VY", "VZ", "YAW"))
    p.add_argument("--tolerance", type=float, nargs=4, default=list(TOLERANCE), metavar=("VX", "VY", "VZ", "YAW"))
    p.add_argument("--answers", metavar="FILE", help="write every answer (JSONL) here")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_config_args(p)
    p.set_defaults(func=cmd_llm)


def cmd_llm(args) -> int:
    from ..config import ConfigError, load_config, resolve_path
    from .scenes import memory_of, read_jsonl

    if args.limit < 0:
        print("dronesem eval llm: --limit must be positive", file=sys.stderr)
        return 2
    config = load_config(args.config, args.overrides)
    path = resolve_path(args.scenes)
    if not path.is_file():
        print(f"dronesem eval llm: scenes file {args.scenes!r} not found", file=sys.stderr)
        return 2

    def bad(n, why):
        print(f"dronesem eval llm: {args.scenes}:{n}: skipped, {why}", file=sys.stderr)

    scenes = read_jsonl(path, on_bad=bad)
    if args.limit:
        scenes = scenes[: args.limit]
    if not scenes:
        print(f"dronesem eval llm: no usable scene in {args.scenes}", file=sys.stderr)
        return 2
    try:
        # The J_k the scenes carry decides llm.memory: an adapter trained with the other is flagged.
        config["llm"]["memory"] = memory_of(scenes)
    except ValueError as e:
        print(f"dronesem eval llm: {args.scenes}: {e}", file=sys.stderr)
        return 2
    models = list(args.model)
    policies = list(args.policy)
    if not models and not policies:
        models = ["base"] + ([DEFAULT_ADAPTER] if resolve_path(DEFAULT_ADAPTER).is_file() else [])
        policies = ["rule"]
    try:
        runs = unique_names([model_config(config, m) for m in models], models)
    except ConfigError as e:
        print(f"dronesem eval llm: {e}", file=sys.stderr)
        return 2
    labels = [tuple(float(s["label"][k]) for k in KEYS) for s in scenes]
    timeout_ms = float(config["orchestrator"]["llm_timeout_s"]) * 1000
    quiet = args.json
    t_all = time.monotonic()
    results: list[tuple[Answers, dict]] = []
    for name, cfg in runs:
        t0 = time.monotonic()
        log = None if quiet else _progress(name)
        try:
            ans = run_llm(name, scenes, cfg, log)
        except Exception as e:  # a model that does not load: say so, score the others
            print(f"dronesem eval llm: {name}: {type(e).__name__}: {e}", file=sys.stderr)
            continue
        if ans.info.get("lora_error"):
            print(f"dronesem eval llm: {ans.info['lora_error']}", file=sys.stderr)
        ans.info["wall_s"] = round(time.monotonic() - t0, 1)
        results.append((ans, score(labels, ans, args.dead_band, args.tolerance, timeout_ms)))
    if "rule" in policies:
        ans = run_rule(scenes, config)
        results.append((ans, score(labels, ans, args.dead_band, args.tolerance)))
    if not results:
        return 2
    if args.answers:
        _write_answers(args.answers, scenes, results)
    summary = {
        "scenes_file": args.scenes, "scenes": len(scenes), "dead_band": args.dead_band,
        "tolerance": args.tolerance, "wall_s": round(time.monotonic() - t_all, 1),
        "policies": {a.name: {**row, "info": a.info} for a, row in results}, "paper": PAPER,
    }
    print(format_table(summary))
    if args.json:
        print(json.dumps(summary, separators=(",", ":"), default=str))
    return 0


def _progress(name: str):
    state = {"t": time.monotonic()}

    def log(i, n):
        if i == n or time.monotonic() - state["t"] > 15:
            state["t"] = time.monotonic()
            print(f"  {name}: {i}/{n} scenes", file=sys.stderr, flush=True)

    return log


def _write_answers(path: str, scenes: list[dict], results) -> None:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w") as f:
        for i, s in enumerate(scenes):
            row = {"scene": i, "label": s["label"], "why": s.get("why")}
            for a, _ in results:
                row[a.name] = {"values": a.values[i], "text": a.texts[i], "ms": round(a.ms[i], 2)}
            f.write(json.dumps(row) + "\n")


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _ms(v) -> str:
    return "-" if v is None else (f"{v:.0f}" if v >= 10 else f"{v:.2f}")


def format_table(summary: dict) -> str:
    head = ("| policy | direction acc. | all 4 | F1 | EM | PM (±0.1) | PM 10 % (paper) | EM 10 % (paper) | "
            "BLEU | ROUGE-L | median ms | p95 ms | mean ms | invalid |")
    lines = [f"{summary['scenes']} scenes from {summary['scenes_file']} in {summary['wall_s']:.0f} s",
             "", head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in summary["policies"].items():
        lines.append(
            f"| {name} | {_pct(r['accuracy'])} | {_pct(r['all4'])} | {r['f1']:.2f} | {_pct(r['em'])} | "
            f"{_pct(r['pm'])} | {_pct(r['paper_pm10'])} | {_pct(r['paper_em10'])} | {r['bleu']:.2f} | "
            f"{r['rouge_l']:.2f} | {_ms(r['median_ms'])} | {_ms(r['p95_ms'])} | {_ms(r['mean_ms'])} | "
            f"{_pct(r['invalid'])} |")
    p = summary["paper"]
    lines.append(f"| paper: fine-tuned SmolLM2-360M | {_pct(p['accuracy'])} | - | {p['f1']:.2f} | {_pct(p['em'])} | - | "
                 f"{_pct(p['pm'])} | - | {p['bleu']:.2f} | {p['rouge_l']:.2f} | - | - | {p['mean_ms']:.0f} | - |")
    lines.append("")
    lines.append("direction accuracy per key (vx / vy / vz / yaw): " + "; ".join(
        f"{name} " + " / ".join(_pct(v) for v in r["accuracy_per_key"].values())
        for name, r in summary["policies"].items()))
    return "\n".join(lines)


if __name__ == "__main__":  # python -m dronesem.evaluation.llm_eval ...
    ap = argparse.ArgumentParser(prog="dronesem eval")
    register(ap.add_subparsers(dest="evaluation", required=True))
    a = ap.parse_args(["llm", *sys.argv[1:]])
    sys.exit(a.func(a))
