"""The static instructions (the paper's Ollama modelfile, cut to what a small
model needs). They never change between decisions, so backends keep them in
the model's cache and each decision pays only for J_k and the answer."""

from __future__ import annotations

import json

from ..structured_input import INPUT_FORMS

_INTRO = "You pilot a small indoor drone. Each message"
_INPUT = {
    "paper": """ is JSON:
- detections: objects seen by the camera with name, distance ahead in m, dimensions [h,w,l] in m, orientation in deg and direction.
- response.Context: a description of the scene.
- response.IMU: acceleration m/s2 and rotation rad/s.
- response.sensor_data: free space around the drone in mm per side, after the safety margin.""",
    "compact": """ describes what it senses, one item per line, distances in decimetres:
- scene: a description of the scene.
- mode (when given): what the drone has been doing (following a wall, passing or turning into an opening, turning, seeking).
- seen: objects the camera sees: name, distance, direction.
- depth: free distance ahead on the left, centre and right of the image.
- way (when given): the way to the nearest place not yet seen: left, right or ahead, degrees off the heading, distance to fly.
- clear: free space around the drone, after the safety margin: up, down, left, right, front, back.
- mid: how far the middle between floor and ceiling is above the drone (negative: below).""",
}
_RULES = """
Priorities: sensors 50%, detections 30%, scene 20%.
Rules, most important first:
1. If any clearance is 30 mm or less, move away from that side toward the greatest clearance.
2. Move toward the side with the greatest clearance; do not fly toward a close object. Yaw toward the free side before advancing.
3. Keep Up Clearance about equal to Bottom Clearance.
4. Slow down near objects."""
_ANSWER = {
    "json": """
Answer with JSON only: {"output":{"vx":m/s forward,"vy":m/s right,"vz":m/s up,"yaw":rad, positive right}}. Limits: |vx|,|vy| 0.5, |vz| 0.3.""",
    "levels": """
Answer with four digits only, one level each for vx (forward), vy (right), vz (up) and yaw (turn right): 5 is zero, 6 to 9 more and more positive, 4 to 1 more and more negative.""",
}
ANSWERS = tuple(_ANSWER)
# The answer form each llm.constrain decodes: level digits, or the paper's JSON
# (forced and the GBNF grammar write the same text).
ANSWER_OF_CONSTRAIN = {"levels": "levels", "forced": "json", "grammar": "json"}
assert set(ANSWER_OF_CONSTRAIN.values()) == set(ANSWERS), "a constraint writing an answer without instructions"


def constrain_for(answer: str) -> str:
    """The ``llm.constrain`` to set for answers in ``answer`` (json: forced)."""
    return next(c for c, a in ANSWER_OF_CONSTRAIN.items() if a == answer)
assert set(_INPUT) == set(INPUT_FORMS), "a J_k form without its description (or the reverse)"


def system(input_form: str = "paper", answer: str = "json") -> str:
    """The full instructions for J_k in ``input_form`` and answers in ``answer``."""
    return _INTRO + _INPUT[input_form] + _RULES + _ANSWER[answer]


SYSTEM = system()

# One worked example: the paper's scene and its label (section "Central Large
# Language Model Performance"): right is roomier than left and a table is ahead,
# so the drone moves right (vy +0.5) with a slight counter-clockwise turn,
# -8.02 deg = -0.14 rad (yaw is positive to the right, so counter-clockwise is
# negative). docs/architecture.md §8.
EXAMPLE_INPUT = (
    '{"detections":[{"Name of the detected object":"table","How much further is the object":2.0,'
    '"dimensions":[1.3,0.7,1.8],"orientation":102,"direction":"ahead"},'
    '{"Name of the detected object":"sofa","How much further is the object":3.6,'
    '"dimensions":[0.5,0.5,0.5],"orientation":105,"direction":"ahead left"}],'
    '"response":{"Context where the detected objects are":"A living room with a sofa, a chair and a table.",'
    '"IMU":{"accel_mps2":[-0.1,0.1,9.8],"gyro_rps":[-0.02,-0.19,-0.09]},'
    '"sensor_data":{"Up Clearance":1833,"Bottom Clearance":1627,"Left Clearance":1243,'
    '"Right Clearance":1911,"Front Clearance":3592,"Back Clearance":1531}}}'
)
EXAMPLE_OUTPUT = '{"output":{"vx":0.0,"vy":0.5,"vz":0.0,"yaw":-0.14}}'


# ``llm.prompt: short``: the one line a fine-tuned model was trained with
# (scripts/finetune_llm.py); it knows the rest from its training, and each
# training step pays for ~25 system tokens instead of ~270.
SYSTEM_SHORT = "You pilot a small indoor drone. Answer each JSON input with the velocity command as JSON."
PROMPTS = ("full", "short")


def example_io(input_form: str = "paper", answer: str = "json") -> tuple[str, str]:
    """The worked example's J_k and its label, in these forms."""
    from ..output import levels_text
    from ..structured_input import render_text

    label = json.loads(EXAMPLE_OUTPUT)["output"]
    out = EXAMPLE_OUTPUT if answer == "json" else levels_text(label)
    return render_text(EXAMPLE_INPUT, input_form), out


def messages(dynamic: str, example: bool = True, prompt: str = "full", input_form: str = "paper",
             answer: str = "json") -> list[dict]:
    """The chat: system instructions, the worked example, then J_k. With
    ``prompt="short"``: the short system line and J_k only (no example)."""
    if prompt not in PROMPTS:
        raise ValueError(f"llm.prompt must be one of {', '.join(PROMPTS)}, got {prompt!r}")
    if input_form not in INPUT_FORMS:
        raise ValueError(f"llm.input must be one of {', '.join(INPUT_FORMS)}, got {input_form!r}")
    if prompt == "short":
        return [{"role": "system", "content": SYSTEM_SHORT}, {"role": "user", "content": dynamic}]
    out = [{"role": "system", "content": system(input_form, answer)}]
    if example:
        ex_in, ex_out = example_io(input_form, answer)
        out += [
            {"role": "user", "content": ex_in},
            {"role": "assistant", "content": ex_out},
        ]
    out.append({"role": "user", "content": dynamic})
    return out
