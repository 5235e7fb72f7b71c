"""The LLM's answer: its schema, a grammar that forces it, and the parser that
validates and clamps whatever text actually came back.

The paper's output is ``{"output": {"vx": float, "vy": float, "vz": float,
"yaw": float}}``: m/s in the body frame (forward, right, up) and the heading
change in rad, positive to the right. Nothing reaches the vehicle without
passing ``clamp`` against the ``limits:`` section.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

KEYS = ("vx", "vy", "vz", "yaw")

# For servers that take a JSON schema (OpenAI response_format, llama-server, Ollama, vLLM).
SCHEMA: dict = {
    "type": "object",
    "properties": {
        "output": {
            "type": "object",
            "properties": {k: {"type": "number"} for k in KEYS},
            "required": list(KEYS),
            "additionalProperties": False,
        }
    },
    "required": ["output"],
    "additionalProperties": False,
}

# The same shape as a llama.cpp grammar, tighter than the schema: no whitespace
# and at most two decimals, because every character the model writes is a
# decode step (a generic JSON number lets a small model ramble 16 digits).
GBNF = r'''root ::= "{\"output\":{\"vx\":" num ",\"vy\":" num ",\"vz\":" num ",\"yaw\":" num "}}"
num ::= "-"? [0-9] ("." [0-9] [0-9]?)?
'''

# What the grammar makes the model start with; prefilling it saves decode steps.
PREFIX = '{"output":{"vx":'


# ``llm.constrain: levels``: each value is one digit token, a level of its key
# (RT-2's action tokens, per axis). 5 is zero; the digits above it go positive
# (forward, right, up, turn right), the ones below negative. The steps are the
# ones the teacher's labels use (docs/architecture.md §12): 0.1 m/s near walls
# and doorways, 0.5 m/s in the open, turns up to its 0.8 rad.
LEVELS: dict[str, dict[str, float]] = {
    "vx": {"1": -0.5, "2": -0.3, "3": -0.2, "4": -0.1, "5": 0.0, "6": 0.1, "7": 0.2, "8": 0.3, "9": 0.5},
    "vy": {"1": -0.5, "2": -0.3, "3": -0.2, "4": -0.1, "5": 0.0, "6": 0.1, "7": 0.2, "8": 0.3, "9": 0.5},
    "vz": {"2": -0.3, "3": -0.2, "4": -0.1, "5": 0.0, "6": 0.1, "7": 0.2, "8": 0.3},
    "yaw": {"1": -0.8, "2": -0.4, "3": -0.2, "4": -0.1, "5": 0.0, "6": 0.1, "7": 0.2, "8": 0.4, "9": 0.8},
}


def decimals_per_key(max_decimals) -> tuple[int, ...]:
    """``llm.max_decimals`` (1 or 2, or a list of four: vx, vy, vz, yaw) per key;
    ValueError naming the setting otherwise."""
    per_key = tuple(max_decimals) if isinstance(max_decimals, (list, tuple)) else (max_decimals,) * len(KEYS)
    if len(per_key) != len(KEYS) or any(d not in (1, 2) or isinstance(d, bool) for d in per_key):
        raise ValueError(f"llm.max_decimals must be 1 or 2, or a list of four (vx, vy, vz, yaw), got {max_decimals!r}")
    return per_key


def level_of(key: str, value: float) -> str:
    """The digit of ``key``'s level nearest ``value`` (a tie goes toward zero)."""
    table = LEVELS[key]
    return min(table, key=lambda d: (abs(table[d] - float(value)), abs(table[d])))


def levels_text(label: dict) -> str:
    """A command as its four level digits, vx vy vz yaw (``{"vx":0,"vy":0.5,...}`` -> ``"5954"``)."""
    return "".join(level_of(k, label[k]) for k in KEYS)


def from_levels(digits: str) -> dict[str, float]:
    """Four level digits -> the command's values; OutputError when one is not a level."""
    if len(digits) != len(KEYS):
        raise OutputError(f"expected {len(KEYS)} level digits (vx vy vz yaw), got {digits!r}")
    out = {}
    for k, d in zip(KEYS, digits):
        if d not in LEVELS[k]:
            raise OutputError(f"{d!r} is not a level of {k} (one of {''.join(LEVELS[k])})")
        out[k] = LEVELS[k][d]
    return out


def json_text(values: dict) -> str:
    """The paper's answer text for these values, as the parser reads it."""
    return json.dumps({"output": {k: float(values[k]) + 0.0 for k in KEYS}}, separators=(",", ":"))


class OutputError(ValueError):
    """The model's text is not a valid command; the message says what is wrong."""


@dataclass
class Velocity:
    vx: float
    vy: float
    vz: float
    yaw: float
    clamped: bool = False  # a value was outside the limits and was cut

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.vx, self.vy, self.vz, self.yaw)


def _limit(value: float, bound: float) -> float:
    return max(-bound, min(bound, value))


def clamp(vx: float, vy: float, vz: float, yaw: float, limits: dict) -> Velocity:
    """Cut each value to its limit; a non-finite value becomes 0 (no motion)."""
    bounds = (float(limits["vxy"]), float(limits["vxy"]), float(limits["vz"]), float(limits["yaw"]))
    out, cut = [], False
    for v, b in zip((vx, vy, vz, yaw), bounds):
        v = float(v)
        if not math.isfinite(v):
            out.append(0.0)
            cut = True
            continue
        c = _limit(v, b)
        cut = cut or c != v
        out.append(c)
    return Velocity(*out, clamped=cut)


def _first_object(text: str) -> str | None:
    """The first balanced {...} in text (models sometimes wrap JSON in prose)."""
    start = text.find("{")
    while start != -1:
        depth, in_str, esc = 0, False, False
        for i in range(start, len(text)):
            ch = text[i]
            if in_str:
                if esc:
                    esc = False
                elif ch == "\\":
                    esc = True
                elif ch == '"':
                    in_str = False
            elif ch == '"':
                in_str = True
            elif ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
                if depth == 0:
                    return text[start:i + 1]
        start = text.find("{", start + 1)
    return None


def _reject_constant(name: str):
    raise OutputError(f"non-finite number {name} in the output")


def parse(text: str | None, limits: dict) -> Velocity:
    """Text -> clamped Velocity, or OutputError saying what is wrong."""
    if text is None or not str(text).strip():
        raise OutputError("empty output")
    text = str(text)
    blob = _first_object(text)
    if blob is None:
        raise OutputError(f"no complete JSON object in the output: {text[:60]!r}")
    try:
        data = json.loads(blob, parse_constant=_reject_constant)
    except OutputError:
        raise
    except (ValueError, RecursionError) as e:  # JSONDecodeError, or an integer past Python's digit limit
        raise OutputError(f"output is not valid JSON ({getattr(e, 'msg', e)})") from None
    if not isinstance(data, dict):
        raise OutputError("output is not a JSON object")
    inner = data.get("output", data if all(k in data for k in KEYS) else None)
    if not isinstance(inner, dict):
        raise OutputError('missing the "output" object')
    values = []
    for k in KEYS:
        if k not in inner:
            raise OutputError(f'"output" has no {k!r}')
        v = inner[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise OutputError(f"{k} is not a number: {v!r}"[:80])
        try:
            fv = float(v)
        except OverflowError:  # an integer with hundreds of digits: clamp it like any huge value
            fv = 1e308 if v > 0 else -1e308
        if not math.isfinite(fv):
            raise OutputError(f"{k} is not finite: {v!r}")
        values.append(fv)
    return clamp(*values, limits)
