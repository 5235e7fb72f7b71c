"""The LLM prompt's worked example is the paper's scene with the paper's label."""

import json
import math

from dronesem.decide.llm import prompt


def test_example_output_is_the_papers_label():
    # Paper, "Central Large Language Model Performance": vx 0.0, vy 0.5, vz 0.0,
    # yaw -8.02 deg, "a slight counterclockwise rotation". Yaw is positive to the
    # right (clockwise seen from above), so it is negative here.
    out = json.loads(prompt.EXAMPLE_OUTPUT)["output"]
    assert out["vx"] == 0.0 and out["vy"] == 0.5 and out["vz"] == 0.0
    assert out["yaw"] == round(math.radians(-8.02), 2) == -0.14


def test_example_input_is_the_papers_scene():
    j = json.loads(prompt.EXAMPLE_INPUT)
    s = j["response"]["sensor_data"]
    assert (s["Left Clearance"], s["Right Clearance"], s["Front Clearance"]) == (1243, 1911, 3592)
    names = {d["Name of the detected object"]: d["How much further is the object"] for d in j["detections"]}
    assert names == {"table": 2.0, "sofa": 3.6}


def test_example_is_in_the_chat():
    msgs = prompt.messages("{}", example=True)
    assert [m["role"] for m in msgs] == ["system", "user", "assistant", "user"]
    assert msgs[2]["content"] == prompt.EXAMPLE_OUTPUT
