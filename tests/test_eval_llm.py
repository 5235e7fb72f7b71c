"""`dronesem eval llm`: the teacher's rule, scenes built as the pipeline builds
J_k, the held-out set, the metrics, the adapter loading of the llama backend,
and the fine-tuning data format. Nothing here trains."""

import json
import math

import pytest

from dronesem.cli import main as cli_main
from dronesem.config import load_config
from dronesem.decide import shield
from dronesem.decide.llm import prompt
from dronesem.decide.llm.llama_backend import LlamaCppBackend
from dronesem.decide.llm.tiny_gguf import write_tiny_llama, write_tiny_lora
from dronesem.decide.output import parse
from dronesem.evaluation import llm_eval
from dronesem.evaluation.scenes import (PAPER_LABEL, SceneMaker, paper_example, read_jsonl,
                                        write_jsonl)
from dronesem.evaluation.sft import answer_text, number_text
from dronesem.evaluation.teacher import Teacher
from dronesem.sim.world import load_floor_plan

HELDOUT = "configs/eval/llm_heldout.jsonl"
OPEN = {"front": 3000, "back": 1500, "left": 1200, "right": 1500, "up": 1200, "down": 1150}


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def house():
    return load_floor_plan("configs/world.yaml")


@pytest.fixture(scope="module")
def teacher(config, house):
    return Teacher(house, config)


# --- the teacher ------------------------------------------------------------------------------------
def test_teacher_leads_from_the_porch_through_the_living_room_to_the_pad(teacher):
    # Facing east in the porch: the route goes east to the door into room 2.
    lab = teacher.label(2.0, 2.0, 0.0, OPEN)
    assert lab.why == "route" and lab.vx > 0.3 and abs(lab.yaw) < 0.1
    assert 3.0 < lab.waypoint[0] < 4.2
    # In the living room facing east, the way on is north (the door to the hall): turn left.
    lab = teacher.label(5.0, 2.0, 0.0, OPEN)
    assert lab.yaw < -0.3 and lab.vy < 0
    # Facing west, the same place: turn right.
    lab = teacher.label(5.0, 2.0, math.pi, OPEN)
    assert lab.yaw > 0.3
    # The cost to go falls along the route 1 -> 2 -> 4 -> 6.
    costs = [teacher.label(x, y, 0.0, OPEN).cost_to_go_m for x, y in ((2, 2), (6, 3.5), (6, 6), (9, 6))]
    assert costs == sorted(costs, reverse=True)


def test_teacher_hovers_on_the_pad_and_obeys_the_shield(teacher, config):
    assert teacher.label(10.0, 5.6, 0.0, OPEN).as_dict() == {"vx": 0.0, "vy": 0.0, "vz": 0.0, "yaw": 0.0}
    tight = dict(OPEN, left=20)
    lab = teacher.label(2.0, 2.0, 0.0, tight)
    r = shield.reflex(tight, 30, config["shield"]["reflex_speed"], 0.3, 300)
    assert lab.why == "reflex" and lab.vy == round(r.vy, 1) > 0 and lab.yaw == 0.0
    # A near wall slows the drone and pushes it away; vertical centring climbs.
    near = dict(OPEN, right=150, up=1500, down=700)
    lab = teacher.label(2.0, 2.0, 0.0, near)
    assert lab.vy < 0 and lab.vx < teacher.label(2.0, 2.0, 0.0, OPEN).vx and lab.vz > 0
    # Labels carry the model's precision.
    for v, d in zip(lab.as_dict().values(), (1, 1, 1, 2)):
        assert round(v, d) == v


# --- scenes ------------------------------------------------------------------------------------------
def test_scenes_are_built_by_the_pipeline_and_labelled_by_the_teacher(config, house):
    maker = SceneMaker(config, house, seed=3, world_name="configs/world.yaml")
    try:
        obs = maker.observe(2.0, 2.0, 1.0, 0.0, 0.0)
        data = obs.j.data  # the paper's form is what the scene files hold
        adjusted = shield.adjust(obs.sensors.tof_mm, config["shield"]["offsets_mm"])
        assert data["response"]["sensor_data"]["Left Clearance"] == adjusted["left"]
        assert 1400 < adjusted["left"] + 250 < 2300  # the porch is 4 m wide: ~2 m to each side
        assert data["response"]["depth_ahead_m"] and data["response"]["Context where the detected objects are"]
        recs = list(maker.rollouts(6, steps=3))
    finally:
        maker.close()
    assert len(recs) == 6
    for r in recs:
        x, y, _, yaw_deg = r["pose"]
        adj = llm_eval.adjusted_from_input(r["input"])
        assert r["label"] == Teacher(house, config).label(x, y, math.radians(yaw_deg), adj).as_dict() or \
            abs(math.radians(yaw_deg)) > 3.1  # (the pose's yaw is rounded to 0.1 deg)


def test_the_paper_example_is_the_prompt_example_with_the_paper_label(config):
    r = paper_example(config)
    assert r["input"] == prompt.EXAMPLE_INPUT
    assert r["label"] == PAPER_LABEL == {"vx": 0.0, "vy": 0.5, "vz": 0.0, "yaw": -0.14}
    assert math.isclose(math.degrees(-0.14), -8.02, abs_tol=0.01)


def test_heldout_set_is_the_paper_house_with_its_example_first(config):
    scenes = read_jsonl(HELDOUT)
    assert len(scenes) >= 200
    assert scenes[0]["input"] == prompt.EXAMPLE_INPUT and scenes[0]["label"] == PAPER_LABEL
    assert {s["world"] for s in scenes[1:]} == {"configs/world.yaml"}
    assert len({s["room"] for s in scenes[1:]}) == 6  # every room of the house
    for s in scenes:
        parse(answer_text(s["label"]), config["limits"])  # labels are valid commands


def test_malformed_lines_are_reported_with_their_number_and_skipped(tmp_path):
    p = tmp_path / "train.jsonl"
    good = {"input": "{}", "label": {"vx": 0.1, "vy": 0.0, "vz": 0.0, "yaw": 0.0}}
    write_jsonl([good], p)
    with p.open("a") as f:
        f.write("{not json\n")
        f.write(json.dumps({"input": "{}", "label": {"vx": "fast"}}) + "\n")
        f.write("\n")
        f.write(json.dumps(good) + "\n")
    bad = []
    assert len(read_jsonl(p, on_bad=lambda n, why: bad.append((n, why)))) == 2
    assert [n for n, _ in bad] == [2, 3]
    assert "label.vx" in bad[1][1]


# --- metrics -------------------------------------------------------------------------------------------
LABELS = [(0.4, 0.0, 0.0, -0.2), (0.0, 0.5, 0.0, -0.14), (0.2, -0.1, 0.3, 0.5)]


def test_perfect_answers_score_one_and_invalid_ones_zero():
    perfect = llm_eval.score(LABELS, llm_eval.Answers("p", values=list(LABELS), ms=[100.0, 200.0, 300.0]))
    for k in ("accuracy", "all4", "f1", "em", "pm", "paper_pm10", "paper_em10"):
        assert perfect[k] == pytest.approx(1.0), k
    assert perfect["bleu"] == pytest.approx(1.0) and perfect["rouge_l"] == pytest.approx(1.0)
    assert perfect["median_ms"] == 200.0 and perfect["invalid"] == 0.0
    none = llm_eval.score(LABELS, llm_eval.Answers("n", values=[None] * 3, ms=[1.0] * 3))
    assert none["accuracy"] == none["em"] == none["pm"] == none["bleu"] == 0.0 and none["invalid"] == 1.0


def test_direction_and_match_definitions():
    # Right direction on every key, values off by 0.1: direction 100 %, EM 0, PM (±0.1) 100 %.
    near = [(0.3, 0.0, 0.0, -0.3), (0.0, 0.4, 0.0, -0.24), (0.3, -0.2, 0.2, 0.4)]
    r = llm_eval.score(LABELS, llm_eval.Answers("a", values=near, ms=[1.0] * 3))
    assert r["accuracy"] == 1.0 and r["em"] == 0.0 and r["pm"] == 1.0
    # The paper's 10 %: 0.45 for 0.5 matches, 0.3 for 0.4 does not, 0 needs 0.
    assert llm_eval.within_10pct(0.45, 0.5) and not llm_eval.within_10pct(0.3, 0.4)
    assert llm_eval.within_10pct(0.0, 0.0) and not llm_eval.within_10pct(0.1, 0.0)
    # Inside the dead band is "no motion".
    assert llm_eval.direction(0.04, 0.05) == 0 and llm_eval.direction(-0.1, 0.05) == -1
    assert llm_eval.command_text((0.0, 0.5, 0.0, -0.14)) == "vx: 0.0, vy: 0.5, vz: 0.0, yaw: -0.14"
    assert llm_eval.macro_f1([1, 1, 0, -1], [1, 0, 0, -1]) == pytest.approx((2 / 3 + 2 / 3 + 1) / 3)


def test_eval_llm_command_scores_the_rule_policy(capsys):
    assert cli_main(["eval", "llm", "--policy", "rule", "--limit", "12", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    row = summary["policies"]["rule policy"]
    assert summary["scenes"] == 12 and 0.0 <= row["accuracy"] <= 1.0 and row["invalid"] == 0.0
    assert any(line.startswith("| rule policy |") for line in out)


def test_eval_llm_refuses_a_missing_model_or_scenes_file(capsys, tmp_path):
    assert cli_main(["eval", "llm", "--model", str(tmp_path / "none.gguf"), "--limit", "1"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli_main(["eval", "llm", "--policy", "rule", "--scenes", str(tmp_path / "x.jsonl")]) == 2
    assert "not found" in capsys.readouterr().err


def test_eval_llm_scores_the_rule_led_set_and_refuses_a_mixed_one(capsys, tmp_path):
    """configs/eval/llm_heldout_rule.jsonl: the paper's house, rule-led, J_k with
    the rule policy's state; the rule policy answering from a fresh state (without
    that memory) does not score what its own labels would. A file that mixes J_k
    with and without the state is refused in one line."""
    rule_set = "configs/eval/llm_heldout_rule.jsonl"
    scenes = read_jsonl(rule_set)
    assert len(scenes) >= 200 and {s["world"] for s in scenes} == {"configs/world.yaml"}
    assert all(json.loads(s["input"])["memory"] and s["why"].startswith("rule ") for s in scenes)
    assert cli_main(["eval", "llm", "--policy", "rule", "--scenes", rule_set, "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["policies"]["rule policy"]
    assert 0.3 < row["accuracy"] < 0.95
    mixed = tmp_path / "mixed.jsonl"
    mixed.write_text(open(rule_set).readline() + open(HELDOUT).readline())
    assert cli_main(["eval", "llm", "--policy", "rule", "--scenes", str(mixed)]) == 2
    assert "the scenes mix J_k forms (1 none, 1 rule" in capsys.readouterr().err


def test_eval_llm_runs_a_model_through_the_backend(tmp_path, capsys):
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    assert cli_main(["eval", "llm", "--model", str(tiny), "--limit", "3", "--json", "--set", "llm.example=false",
                     "--set", "llm.n_ctx=4096", "--set", f"llm.cache_dir={tmp_path / 'cache'}"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["policies"]["tiny.gguf"]
    assert row["scenes"] == 3 and row["median_ms"] > 0 and row["invalid"] == 0.0


# --- the adapter ------------------------------------------------------------------------------------
@pytest.mark.parametrize("content", [None, b"GGUF\x03\x00garbage", b"not even gguf"])
def test_missing_or_corrupt_adapter_falls_back_to_the_base_model(tmp_path, caplog, content):
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    adapter = tmp_path / "adapter.gguf"
    if content is not None:
        adapter.write_bytes(content)
    b = LlamaCppBackend(tiny, n_ctx=4096, example=False, lora=adapter)
    with caplog.at_level("ERROR", logger="dronesem.llm"):
        b.load()
    try:
        err = b.describe()["lora_error"]
        assert str(adapter) in err and "using the base model tiny.gguf" in err and "\n" not in err
        assert any(str(adapter) in r.getMessage() for r in caplog.records)
        assert b.describe()["lora"] is None
        parse(b.decide(prompt.EXAMPLE_INPUT).text, {"vxy": 0.5, "vz": 0.3, "yaw": 3.15})
    finally:
        b.close()


def test_an_adapter_is_applied_to_the_model(tmp_path, capsys):
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    adapter = write_tiny_lora(tmp_path / "tiny-lora.gguf")
    assert llm_eval.is_adapter(adapter)
    b = LlamaCppBackend(tiny, n_ctx=4096, example=False, lora=adapter, prompt="short")
    b.load()
    try:
        info = b.describe()
        assert info["lora"] == str(adapter) and info["lora_error"] is None and info["prompt"] == "short"
        assert b.decide(prompt.EXAMPLE_INPUT).text.startswith('{"output":{"vx":')
    finally:
        b.close()
    # eval llm puts an adapter on the base model (here: the tiny one) with the short prompt.
    assert cli_main(["eval", "llm", "--model", str(adapter), "--limit", "2", "--json", "--set",
                     f"llm.model={tiny}", "--set", "llm.n_ctx=4096",
                     "--set", f"llm.cache_dir={tmp_path / 'cache'}"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["policies"]["fine-tuned (tiny-lora.gguf)"]
    assert row["info"]["lora"] == str(adapter) and row["info"]["prompt"] == "short"
    # Two adapters of one file name (two training runs) get a row each, told apart by their path.
    (tmp_path / "run2").mkdir()
    other = write_tiny_lora(tmp_path / "run2" / "tiny-lora.gguf", seed=1)
    assert cli_main(["eval", "llm", "--model", str(adapter), "--model", str(other), "--limit", "1", "--json",
                     "--set", f"llm.model={tiny}", "--set", "llm.n_ctx=4096",
                     "--set", f"llm.cache_dir={tmp_path / 'cache'}"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["policies"]
    assert {rows[f"fine-tuned (tiny-lora.gguf) [{p}]"]["info"]["lora"] for p in (adapter, other)} == {
        str(adapter), str(other)}


def test_an_adapter_of_another_model_is_refused_not_crashed_on(tmp_path):
    """llama.cpp segfaults on an adapter whose shapes do not fit the model."""
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    other = write_tiny_lora(tmp_path / "wide.gguf", n_embd=64)
    b = LlamaCppBackend(tiny, n_ctx=4096, example=False, lora=other)
    b.load()
    try:
        assert "made for another model" in b.describe()["lora_error"] and b.describe()["lora"] is None
        assert b.decide(prompt.EXAMPLE_INPUT).text.startswith('{"output"')
    finally:
        b.close()


def test_a_model_gguf_is_no_adapter(tmp_path):
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    b = LlamaCppBackend(tiny, n_ctx=4096, example=False, lora=tiny)
    b.load()
    try:
        assert "not a LoRA adapter" in b.describe()["lora_error"]
    finally:
        b.close()
    assert not llm_eval.is_adapter(tiny)


def test_short_prompt_has_no_example():
    msgs = prompt.messages("J", prompt="short")
    assert [m["role"] for m in msgs] == ["system", "user"] and msgs[0]["content"] == prompt.SYSTEM_SHORT
    with pytest.raises(ValueError, match="llm.prompt"):
        prompt.messages("J", prompt="long")


# --- fine-tuning sequences --------------------------------------------------------------------------
def test_answer_text_is_what_the_forced_decode_writes():
    assert answer_text({"vx": 0.0, "vy": 0.5, "vz": -0.0, "yaw": -0.14}) == prompt.EXAMPLE_OUTPUT
    assert number_text(1) == "1.0" and number_text(-0.3) == "-0.3"


@pytest.mark.model
def test_training_sequences_are_the_backends_tokens():
    """The fine-tuning sequence of a scene is token for token what the llama
    backend evaluates with llm.prompt short (HF tokenizer from the same GGUF)."""
    from transformers import AutoTokenizer

    from dronesem.decide.llm.locate import default_llm_path
    from dronesem.evaluation.sft import Formatter

    gguf = default_llm_path()
    fmt = Formatter(AutoTokenizer.from_pretrained(str(gguf.parent), gguf_file=gguf.name), prompt="short")
    b = LlamaCppBackend(gguf, n_ctx=2048, prompt="short", example=False)
    b.load()
    try:
        label = {"vx": 0.4, "vy": -0.1, "vz": 0.0, "yaw": -0.37}
        ids, labels = fmt.tokens(prompt.EXAMPLE_INPUT, label)
        backend = b.prompt_tokens(prompt.EXAMPLE_INPUT) + b.prefix_tokens
        assert ids[:len(backend)] == backend
        answer = [t for t in labels if t != -100]
        assert b.llm.detokenize(answer).decode() == answer_text(label)
    finally:
        b.close()


@pytest.mark.model
def test_the_committed_adapter_loads_on_the_real_model(bus_config):
    """models/ holds the fine-tuned adapter; llama.cpp applies it to SmolLM2-135M
    and the answers keep the schema."""
    from dronesem.decide.llm import make_backend
    from dronesem.config import resolve_path

    adapter = resolve_path(llm_eval.DEFAULT_ADAPTER)
    assert adapter.is_file() and llm_eval.is_adapter(adapter)
    bus_config["llm"]["lora"], bus_config["llm"]["prompt"] = str(adapter), "short"
    b = make_backend(bus_config)
    b.load()
    try:
        info = b.describe()
        assert info["lora"] == str(adapter) and info["lora_error"] is None and info["prompt"] == "short"
        parse(b.decide(prompt.EXAMPLE_INPUT).text, bus_config["limits"])
    finally:
        b.close()


@pytest.mark.model
def test_training_sequences_are_the_tokens_the_backend_evaluates():
    """An adapter learns on what it is then asked: the fine-tuning sequence of a
    scene (transformers' tokenizer, sft.Formatter) is the llama backend's prompt
    (llama.cpp's tokenizer) followed by the answer's digit tokens."""
    from transformers import AutoTokenizer

    from dronesem.decide.llm.llama_backend import LlamaCppBackend
    from dronesem.decide.llm.locate import default_llm_path
    from dronesem.decide.structured_input import render_text
    from dronesem.evaluation.sft import IGNORE, Formatter

    gguf = default_llm_path()
    tok = AutoTokenizer.from_pretrained(str(gguf.parent), gguf_file=gguf.name)
    fmt = Formatter(tok, prompt="short", input_form="compact", answer="levels")
    ids, labels = fmt.tokens(prompt.EXAMPLE_INPUT, PAPER_LABEL)
    answer = [t for t in labels if t != IGNORE]
    b = LlamaCppBackend(gguf, n_ctx=1024, constrain="levels", input_form="compact", prompt="short", example=False)
    b.load()
    try:
        assert b.prompt_tokens(render_text(prompt.EXAMPLE_INPUT, "compact")) == ids[: len(ids) - len(answer)]
        assert answer == [int(b.digit_ids[int(d)]) for d in "5954"]  # the paper's label as levels
    finally:
        b.close()


def test_an_adapter_used_with_other_formats_than_it_was_trained_on_is_flagged(tmp_path, caplog):
    """The adapter's report says how it was trained (prompt, J_k form, answer);
    a config that differs gets one warning line naming the keys to set."""
    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    adapter = write_tiny_lora(tmp_path / "tiny-lora.gguf")
    adapter.with_suffix(".json").write_text(json.dumps(
        {"recipe": {"prompt": "short", "input": "compact", "answer": "levels"}}))
    same = LlamaCppBackend(tiny, n_ctx=4096, lora=adapter, prompt="short", input_form="compact",
                           constrain="levels")
    same.load()
    try:
        assert same.describe()["lora_warning"] is None and same.describe()["lora"] == str(adapter)
    finally:
        same.close()
    other = LlamaCppBackend(tiny, n_ctx=4096, lora=adapter, prompt="short", input_form="paper",
                            constrain="forced")
    with caplog.at_level("WARNING", logger="dronesem.llm"):
        other.load()
    try:
        warning = other.describe()["lora_warning"]
        assert warning == ("LLM adapter tiny-lora.gguf was trained with llm.input compact (set: paper), "
                           "llm.constrain levels (set: forced); its answers will be poor: set those keys "
                           "or another llm.lora")
        assert warning in caplog.text and other.describe()["lora"] == str(adapter)  # still applied
    finally:
        other.close()
    # An adapter trained on J_k with the rule policy's mode line, used without it.
    adapter.with_suffix(".json").write_text(json.dumps(
        {"recipe": {"prompt": "short", "input": "compact", "answer": "levels", "memory": "rule"}}))
    plain = LlamaCppBackend(tiny, n_ctx=4096, lora=adapter, prompt="short", input_form="compact",
                            constrain="levels")
    plain.load()
    try:
        assert plain.describe()["lora_warning"] == (
            "LLM adapter tiny-lora.gguf was trained with llm.memory rule (set: none); its answers will be poor: "
            "set those keys or another llm.lora")
    finally:
        plain.close()


# --- the level loss of scripts/finetune_llm.py ------------------------------------------------------
def _finetune_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("finetune_llm", "scripts/finetune_llm.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _DigitTokenizer:
    """Characters as tokens: digit d is id 10 + d."""

    def __call__(self, text, add_special_tokens=False):
        return {"input_ids": [10 + int(c) if c.isdigit() else 1 for c in text]}


def test_level_loss_is_the_cross_entropy_over_each_keys_levels():
    """--loss levels scores what the level decoder chooses: at each answer digit
    a softmax over that key's level tokens only, the mean over the four keys;
    its accuracy counts the rows whose best level is the label's."""
    import torch
    import torch.nn.functional as F
    from transformers import LlamaConfig, LlamaForCausalLM

    from dronesem.decide.output import KEYS, LEVELS, levels_text

    ft = _finetune_script()
    choices = ft.level_choices(_DigitTokenizer())
    assert choices[2] == [10 + int(d) for d in LEVELS["vz"]]  # vz has no 1 or 9
    torch.manual_seed(0)
    model = LlamaForCausalLM(LlamaConfig(vocab_size=24, hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                         num_attention_heads=2, num_key_value_heads=2)).eval()
    labels = [{"vx": 0.5, "vy": 0.0, "vz": 0.0, "yaw": -0.8}, {"vx": 0.1, "vy": -0.3, "vz": 0.2, "yaw": 0.0}]
    seqs = []
    for n, lab in zip((5, 7), labels):
        answer = [10 + int(d) for d in levels_text(lab)]
        seqs.append(([2] * n + answer, [ft.IGNORE] * n + answer))
    batch = ft.collate(seqs, 0)
    with torch.no_grad():
        loss, right = ft.level_loss_of(model, batch, 0.1, choices)
        logits = model(input_ids=batch[0], attention_mask=batch[2]).logits
    want, best = 0.0, [0] * 4
    for k, key in enumerate(KEYS):
        sub = logits[:, -5 + k, choices[k]]
        tgt = torch.tensor([list(LEVELS[key]).index(levels_text(lab)[k]) for lab in labels])
        want += float(F.cross_entropy(sub, tgt, label_smoothing=0.1)) / 4
        best[k] = int((sub.argmax(1) == tgt).sum())
    assert float(loss) == pytest.approx(want, rel=1e-5) and right == best
    # With class weights each row weighs by its label's level; the smoothing spread
    # over the other levels is not weighted (it would pull every row toward the rare ones).
    weights = [torch.linspace(0.5, 4.0, len(c)) for c in choices]
    with torch.no_grad():
        wloss, _ = ft.level_loss_of(model, batch, 0.1, choices, weights=weights)
    want_w = 0.0
    for k, key in enumerate(KEYS):
        sub = logits[:, -5 + k, choices[k]]
        tgt = torch.tensor([list(LEVELS[key]).index(levels_text(lab)[k]) for lab in labels])
        ce = F.cross_entropy(sub, tgt, label_smoothing=0.1, reduction="none")
        w = weights[k][tgt]
        want_w += float((ce * w).sum() / w.sum()) / 4
    assert float(wloss) == pytest.approx(want_w, rel=1e-5)
    # Free-running: each digit after the model's own earlier ones, as the level decoder runs it.
    with torch.no_grad():
        free = ft.free_running_right(model, batch, choices)
        ids = batch[0].clone()
        want_free = []
        for k, key in enumerate(KEYS):
            sub = model(input_ids=ids, attention_mask=batch[2]).logits[:, -5 + k, choices[k]]
            pick = torch.tensor(choices[k])[sub.argmax(1)]
            want_free.append(int((pick == batch[1][:, -4 + k]).sum()))
            ids[:, -4 + k] = pick
    assert free == want_free and free[0] == right[0]  # the first digit reads no earlier one


def test_class_weights_lift_the_rare_levels():
    """--class-weight W: a level's weight is its training share to the power -W,
    normalised to mean 1 over the levels seen; W = 0 is plain cross-entropy."""
    from dronesem.decide.output import levels_text

    ft = _finetune_script()
    choices = ft.level_choices(_DigitTokenizer())
    labels = [{"vx": 0.5, "vy": 0.0, "vz": 0.0, "yaw": 0.0}] * 9 + [{"vx": 0.5, "vy": 0.0, "vz": 0.0, "yaw": -0.8}]
    seqs = [([2], [10 + int(d) for d in levels_text(lab)]) for lab in labels]
    w = ft.class_weights(seqs, choices, 0.5)
    yaw = dict(zip("123456789", w[3].tolist()))
    assert yaw["1"] == pytest.approx(3 * yaw["5"])  # 9x rarer, weight x sqrt(9)
    assert yaw["9"] == pytest.approx(yaw["1"])  # never seen: the largest seen weight
    assert (yaw["1"] + yaw["5"]) / 2 == pytest.approx(1.0)
    assert all(float(x) == pytest.approx(1.0) for x in ft.class_weights(seqs, choices, 0.0)[3])


def test_undoing_the_class_weights_divides_them_out_of_the_level_scores(tmp_path, caplog):
    """llm.level_weights: undo subtracts log(weight) from each level's score, with
    the weights from the adapter's report: a level weighted 1e-9 in training then
    wins every key; without weights in the report it says so and scores as is."""
    from dronesem.decide.output import KEYS, LEVELS

    tiny = write_tiny_llama(tmp_path / "tiny.gguf")
    adapter = write_tiny_lora(tmp_path / "tiny-lora.gguf")
    boosted = {"vx": "3", "vy": "7", "vz": "2", "yaw": "9"}
    weights = {k: [1e-9 if d == boosted[k] else 1.0 for d in LEVELS[k]] for k in KEYS}
    recipe = {"prompt": "short", "input": "compact", "answer": "levels", "level_weights": weights}
    adapter.with_suffix(".json").write_text(json.dumps({"recipe": recipe}))
    scene = "scene: none\nseen: none\nclear: 17 14 9 17 33 13\nmid: 2"

    def levels(mode):
        b = LlamaCppBackend(tiny, n_ctx=4096, lora=adapter, prompt="short", input_form="compact",
                            constrain="levels", level_weights=mode)
        b.load()
        try:
            return b.decide(scene).extra["levels"], b.describe()["level_weights_undone"]
        finally:
            b.close()

    assert levels("undo") == ("3729", True)
    kept, undone = levels("keep")
    assert kept != "3729" and undone is False
    recipe.pop("level_weights")
    adapter.with_suffix(".json").write_text(json.dumps({"recipe": recipe}))
    with caplog.at_level("WARNING", logger="dronesem.llm"):
        assert levels("undo") == (kept, False)
    assert "holds no level weights" in caplog.text
    with pytest.raises(ValueError, match="llm.level_weights must be keep or undo"):
        LlamaCppBackend(tiny, level_weights="halve")


def test_export_reports_every_stage_of_a_warm_started_adapter(tmp_path, monkeypatch):
    """--export's report follows each run's --init back to the first stage and
    joins their logs, steps counted on, into one report and one curve."""
    import json

    ft = _finetune_script()

    def stage(name, steps, init=None, level_weights=None):
        run = tmp_path / name
        (run / "best").mkdir(parents=True)
        rows = [{"step": 0, "val_loss": 2.5}] + [{"step": i, "train_loss": 3.0 - i / steps} for i in range(1, steps + 1)]
        rows.append({"step": steps, "val_loss": 1.5, "val_level_acc": {"vx": 0.5, "vy": 0.5, "vz": 0.8, "yaw": 0.4}})
        (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        rep = {"command": f"python scripts/finetune_llm.py --out {run}", "init": init and str(init), "steps": steps,
               "train_s": 10.0 * steps, "best_val_loss": 1.5, "seed": 0, "base": "Base.gguf",
               "recipe": {"lr": 1e-4, "level_weights": level_weights}, "data": {"train": 9, "val": 3},
               "final_val_level_acc": rows[-1]["val_level_acc"]}
        (run / "report.json").write_text(json.dumps(rep))
        return run

    first = stage("first", 4)
    second = stage("second", 3, init=first / "best", level_weights={"vz": [1.0] * 7})
    assert ft.stage_runs(second) == [first, second]
    gguf = tmp_path / "models" / "nav.gguf"
    gguf.parent.mkdir()
    monkeypatch.chdir(tmp_path)  # the report names paths from the current folder, never the machine's
    js, png = ft.write_adapter_report(second, gguf, note="two stages")
    rep = json.loads(js.read_text())
    assert [st["run"] for st in rep["stages"]] == ["first", "second"]
    assert rep["adapter"] == "models/nav.gguf"
    assert rep["steps"] == 7 and rep["train_s"] == 70.0 and rep["note"] == "two stages"
    assert rep["recipe"]["level_weights"] == {"vz": [1.0] * 7}  # what llm.level_weights: undo reads
    assert rep["commands"][-1] == "python scripts/finetune_llm.py --export second --gguf models/nav.gguf"
    monkeypatch.chdir(tmp_path / "models")
    assert ft.adapter_report(second, gguf)["adapter"] == "nav.gguf"
    assert ft.adapter_report(second, gguf)["stages"][0]["run"] == "first"  # outside: the name only
    steps2 = [r["step"] for r in rep["log"] if r["stage"] == 2]
    assert min(steps2) == 4 and max(steps2) == 7  # stage 2 counted on from stage 1's 4 steps
    assert png.is_file() and png.stat().st_size > 1000
    assert not list(gguf.parent.glob("*.jsonl"))  # the joined log lives in the report only
    # A stage started from the committed adapter (--init models/nav.gguf, its run
    # folders gone) goes on from the adapter's own report: its stages, log and commands.
    third = stage("third", 2, init=gguf)
    (third / ft.INIT_REPORT).write_text(js.read_text())  # what training copies from beside the .gguf
    assert ft.stage_runs(third) == [third]
    monkeypatch.chdir(tmp_path)
    rep3 = ft.adapter_report(third, tmp_path / "models" / "nav2.gguf")
    assert [st["run"] for st in rep3["stages"]] == ["first", "second", "third"] and rep3["steps"] == 9
    assert rep3["commands"][: len(rep["commands"])] == rep["commands"]  # the old export included
    assert rep3["commands"][-2:] == [f"python scripts/finetune_llm.py --out {third}",
                                     "python scripts/finetune_llm.py --export third --gguf models/nav2.gguf"]
    assert {r["stage"] for r in rep3["log"]} == {1, 2, 3} and max(r["step"] for r in rep3["log"]) == 9
    (third / ft.INIT_REPORT).unlink()
    with pytest.raises(SystemExit, match="init_report.json not found"):
        ft.adapter_report(third, tmp_path / "models" / "nav2.gguf")
    (first / "report.json").unlink()
    with pytest.raises(SystemExit, match="first/report.json not found"):
        ft.stage_runs(second)


def test_rule_led_scenes_carry_the_policys_state_and_its_decisions(config, house):
    """--teacher rule: the rule policy flies and labels; each J_k holds the state
    it started that decision from, and the label is what it decided from there."""
    from dronesem.decide.rule_policy import RulePolicy
    from dronesem.evaluation.scenes import ahead_from_record, objects_from_record

    maker = SceneMaker(config, house, seed=5, world_name="configs/world.yaml")
    try:
        recs = list(maker.rollouts(12, steps=12, noise_p=0.0, teacher="rule"))
        with pytest.raises(ValueError, match="teacher must be one of planner, rule"):
            next(maker.rollouts(1, teacher="oracle"))
    finally:
        maker.close()
    assert len(recs) == 12
    modes = [json.loads(r["input"])["memory"] for r in recs]
    assert modes[0] == "seek" and all(r["why"] == f"rule {m}" for r, m in zip(recs, modes))
    # Replaying the first flight (until a pose jumps: a new flight) through a fresh
    # policy gives the same states and labels.
    flight = recs[:1]
    for r in recs[1:]:
        if math.dist(r["pose"][:2], flight[-1]["pose"][:2]) > 0.3:
            break
        flight.append(r)
    assert len(flight) >= 3
    pol = RulePolicy(config)
    for r in flight:
        assert pol.memory() == json.loads(r["input"])["memory"]
        d = pol.decide(llm_eval.adjusted_from_input(r["input"]), objects_from_record(r["objects"]), config,
                       ahead=ahead_from_record(r))
        assert r["label"]["vx"] == round(d.vx, 1) + 0.0 and r["label"]["yaw"] == round(d.yaw, 2) + 0.0


def test_bfloat16_only_where_the_cpu_computes_it(tmp_path, monkeypatch):
    """finetune_llm's default compute: bfloat16 autocast on a CPU with AVX512-BF16
    or AMX, float32 where torch would emulate it (6x slower on AVX2)."""
    ft = _finetune_script()
    avx2 = tmp_path / "avx2"
    avx2.write_text("processor : 0\nflags : fpu sse2 avx avx2 fma\n")
    bf = tmp_path / "bf"
    bf.write_text("processor : 0\nflags : fpu avx2 avx512f avx512_bf16\n")
    assert ft.bf16_native("cpu", str(avx2)) is False
    assert ft.bf16_native("cpu", str(bf)) is True
    assert ft.bf16_native("cpu", str(tmp_path / "none")) is False
    # Neither flag: decided when training starts; --fp32 and --bf16 force it.
    monkeypatch.setattr(ft, "train", lambda args: args.bf16)
    assert ft.main([]) is None and ft.main(["--fp32"]) is False and ft.main(["--bf16"]) is True


def test_a_rule_label_reads_the_depth_corridor_as_the_orchestrator_does(config, house):
    """A jamb in the depth map's corridor (nearer than rule_stop_mm) while the ToF
    beam ahead is clear: the rule-led label is the decision the orchestrator's
    rule policy makes with that corridor, and the scene line keeps it."""
    import dataclasses

    from dronesem.decide.rule_policy import RulePolicy
    from dronesem.evaluation.scenes import ahead_from_record

    maker = SceneMaker(config, house, seed=5, world_name="configs/world.yaml")
    try:
        obs = maker.observe(1.5, 1.5, 1.0, 0.0, 0.0)  # the porch, facing along it
        jamb = dataclasses.replace(obs.j, ahead=(150, 120))  # 150 mm ahead, 120 mm to the right
        obs = dataclasses.replace(obs, j=jamb)
        objects = list(obs.detections.objects)
        with_corridor = RulePolicy(config).decide(obs.j.adjusted, objects, config, ahead=jamb.ahead)
        without = RulePolicy(config).decide(obs.j.adjusted, objects, config)
        line, label = maker.record(obs, 1.5, 1.5, 1.0, 0.0, rule=RulePolicy(config))
    finally:
        maker.close()
    assert (with_corridor.vx, with_corridor.vy, with_corridor.yaw) != (without.vx, without.vy, without.yaw)
    assert (label.vx, label.vy) == (round(with_corridor.vx, 1) + 0.0, round(with_corridor.vy, 1) + 0.0)
    assert label.yaw == round(with_corridor.yaw, 2) + 0.0
    assert ahead_from_record(line) == (150, 120) and ahead_from_record({"input": "{}"}) is None


def test_the_frontier_held_out_set_is_the_paper_house_with_the_way():
    """configs/eval/llm_heldout_frontier.jsonl (dagger_llm.py --memory frontier
    --teacher-flies --world configs/world.yaml): the frontier policy's own flights
    through the paper's house, each J_k with the way its map led and its decision
    as the label; a set for an adapter used with llm.memory: frontier."""
    from dronesem.evaluation.scenes import memory_of

    scenes = read_jsonl("configs/eval/llm_heldout_frontier.jsonl")
    assert len(scenes) >= 200 and {s["world"] for s in scenes} == {"configs/world.yaml"}
    assert all(s["why"] == "frontier " + json.loads(s["input"])["way"] for s in scenes)
    assert memory_of(scenes) == "frontier"
