import math

import pytest

from dronesem.decide import output
from dronesem.decide.output import OutputError, parse

LIMITS = {"vxy": 0.5, "vz": 0.3, "yaw": math.pi}


def test_valid_output():
    v = parse('{"output": {"vx": 0.2, "vy": -0.1, "vz": 0.05, "yaw": -0.14}}', LIMITS)
    assert v.as_tuple() == (0.2, -0.1, 0.05, -0.14) and not v.clamped


def test_integers_and_prose_around_the_json():
    v = parse('Sure! {"output":{"vx":0,"vy":1,"vz":0,"yaw":0}} hope this helps', LIMITS)
    assert v.as_tuple() == (0.0, 0.5, 0.0, 0.0) and v.clamped


@pytest.mark.parametrize("text", [
    "", "   ", None, "garbage", "move right please", "{", '{"output": {"vx": 0.1, "vy"',
    '{"output": {"vx": 0.1, "vy": 0.2, "vz": 0.0}}',  # yaw missing
    '{"output": [0.1, 0.2, 0.0, 0.0]}', '[1, 2, 3]', '{"out": {"vx": 1}}',
    '{"output": {"vx": "fast", "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": true, "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": null, "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": NaN, "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": Infinity, "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": -Infinity, "vy": 0, "vz": 0, "yaw": 0}}',
    '{"output": {"vx": 1e400, "vy": 0, "vz": 0, "yaw": 0}}',  # overflows to inf
    "\x00\xff{\x01}",
])
def test_garbage_partial_and_nonfinite_are_rejected(text):
    with pytest.raises(OutputError):
        parse(text, LIMITS)


def test_huge_numbers_are_clamped():
    v = parse('{"output": {"vx": 1e300, "vy": -1e300, "vz": 99, "yaw": -12345}}', LIMITS)
    assert v.as_tuple() == (0.5, -0.5, 0.3, -math.pi) and v.clamped
    big = "9" * 400
    v = parse('{"output": {"vx": %s, "vy": -%s, "vz": 0, "yaw": 0}}' % (big, big), LIMITS)
    assert v.as_tuple()[:2] == (0.5, -0.5)


def test_extra_keys_are_ignored():
    v = parse('{"output": {"vx": 0.1, "vy": 0.0, "vz": 0.0, "yaw": 0.0, "arm": false, "land": true},'
              ' "thoughts": "x"}', LIMITS)
    assert v.as_tuple() == (0.1, 0.0, 0.0, 0.0)


def test_clamp_never_passes_a_nonfinite_value():
    v = output.clamp(float("nan"), float("inf"), -float("inf"), 7.0, LIMITS)
    assert v.as_tuple() == (0.0, 0.0, 0.0, math.pi) and v.clamped


def test_grammar_and_schema_describe_the_same_keys():
    for k in output.KEYS:
        assert f'\\"{k}\\":' in output.GBNF
    assert output.SCHEMA["properties"]["output"]["required"] == list(output.KEYS)
    assert output.GBNF.startswith('root ::= "' + output.PREFIX.replace('"', '\\"'))


def test_integer_past_the_digit_limit_is_rejected_not_raised():
    with pytest.raises(OutputError):
        parse('{"output": {"vx": %s, "vy": 0, "vz": 0, "yaw": 0}}' % ("9" * 5000), LIMITS)


def test_levels_round_trip_the_paper_label():
    """llm.constrain: levels: the paper's label (vy +0.5, yaw -0.14 rad) is 5954,
    and the digits come back as the nearest levels, through the parser."""
    label = {"vx": 0.0, "vy": 0.5, "vz": 0.0, "yaw": -0.14}
    assert output.levels_text(label) == "5954"
    values = output.from_levels("5954")
    assert values == {"vx": 0.0, "vy": 0.5, "vz": 0.0, "yaw": -0.1}
    assert parse(output.json_text(values), LIMITS).as_tuple() == (0.0, 0.5, 0.0, -0.1)


def test_levels_are_symmetric_ordered_and_tie_toward_zero():
    for key, table in output.LEVELS.items():
        values = [table[d] for d in sorted(table)]
        assert values == sorted(values) and table["5"] == 0.0, key
        assert sorted(values) == sorted(-v for v in values), key  # as far left as right
    assert output.level_of("yaw", 0.05) == "5"  # halfway between 0 and 0.1: zero (the dead band)
    assert output.level_of("vx", 9.0) == "9" and output.level_of("vz", -1.0) == "2"  # beyond: the end level


@pytest.mark.parametrize("digits, why", [("595", "expected 4 level digits"), ("5915", "not a level of vz"),
                                         ("x954", "not a level of vx")])
def test_bad_level_digits_are_rejected(digits, why):
    with pytest.raises(OutputError, match=why):
        output.from_levels(digits)


def test_max_decimals_per_key_is_one_rule_for_the_backend_and_the_labels():
    from dronesem.decide.llm.llama_backend import LlamaCppBackend
    from dronesem.evaluation.teacher import decimals_of

    assert output.decimals_per_key(2) == (2, 2, 2, 2)
    assert output.decimals_per_key([1, 1, 1, 2]) == (1, 1, 1, 2)
    assert decimals_of({"llm": {"max_decimals": [1, 1, 1, 2]}}) == (1, 1, 1, 2)
    for bad in (3, [1, 2], True, [1, 1, 1, 0]):
        with pytest.raises(ValueError, match="llm.max_decimals must be 1 or 2"):
            output.decimals_per_key(bad)
        with pytest.raises(ValueError, match="llm.max_decimals must be 1 or 2"):
            LlamaCppBackend("missing.gguf", max_decimals=bad)
