"""The vlm process: the paper's message layout, the HTTP backend against a fake
server, and the stand-in scene description, over real sockets."""

import base64
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from dronesem.bus import Publisher, Subscriber
from dronesem.messages import Depth, DetectedObject, Detections, Frame
from dronesem.vlm import backends, standin
from dronesem.vlm.process import VlmNode

PROMPT = "You are a drone. Avoid obstacles and explore."


def jpeg(w=64, h=48):
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (0, 0, 255)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return buf.tobytes()


def obj(name, x, z):
    return DetectedObject(bbox=[0, 0, 5, 5], score=0.9, class_id=1, class_name=name, center_m=[x, 0.0, z],
                          dims_m=[0.5, 0.5, 0.5])


def test_paper_message_layout():
    url = backends.jpeg_data_url(jpeg(), 80)
    assert url.startswith("data:image/jpeg;base64,")
    raw = base64.b64decode(url.split(",", 1)[1])
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (48, 64, 3)
    req = backends.request(PROMPT, url, 100)
    assert req == {"max_tokens": 100, "messages": [{"role": "user", "content": [
        {"type": "text", "text": PROMPT}, {"type": "image_url", "image_url": {"url": url}}]}]}


def test_bad_jpeg_is_a_clear_error():
    with pytest.raises(ValueError, match="JPEG"):
        backends.jpeg_data_url(b"not a jpeg")


def test_standin_wording():
    d = Detections(frame_id=1, objects=[obj("table", 0.1, 2.5), obj("sofa", -0.5, 1.1)])
    assert standin.describe(d, None) == "In view: a sofa 1.2 m ahead on the left, a table 2.5 m ahead."
    assert standin.describe(Detections(frame_id=1, objects=[obj("armchair", 2.0, 1.0)]), None) == (
        "In view: an armchair 2.2 m on the right.")
    a = np.full((30, 60), 3.0, np.float32)
    a[:, :20] = 0.6
    dep = Depth(frame_id=1, width=60, height=30, dtype="float32", scale=1.0, kind="metric", data=a.tobytes())
    text = standin.describe(None, dep)
    assert text.startswith("No objects detected; open space toward the") and "0.6 m away toward the left" in text
    assert standin.describe(None, None) == "No objects detected and no depth yet."


class FakeVlmServer:
    def __init__(self, content="A hallway with a door on the right."):
        self.requests = []
        fake = self

        class H(BaseHTTPRequestHandler):
            def do_POST(self):
                fake.requests.append(json.loads(self.rfile.read(int(self.headers["Content-Length"]))))
                body = json.dumps({"choices": [{"message": {"content": content}}]}).encode()
                self.send_response(200)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *a):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def run_node(node):
    t = threading.Thread(target=node.run, kwargs={"duration_s": 20}, daemon=True)
    t.start()
    return t


def wait_scene(sub, feed, pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        feed()
        s = sub.recv(50)
        if s is not None and pred(s):
            return s
    raise AssertionError("no scene message")


def test_standin_node_over_sockets(bus_config):
    bus_config["vlm"].update(model="no/such/vlm.gguf", rate_hz=20.0)
    det_pub = Publisher("detections", bus_config)
    sub = Subscriber("scene", bus_config)
    node = VlmNode(bus_config)
    t = run_node(node)
    det = Detections(frame_id=42, objects=[obj("sofa", -0.5, 1.1), obj("table", 0.1, 2.5)], src_stamp=time.time())
    try:
        s = wait_scene(sub, lambda: det_pub.send(det), lambda s: s.frame_id == 42)
        assert s.standin is True
        assert s.description == "In view: a sofa 1.2 m ahead on the left, a table 2.5 m ahead."
        assert [o.class_name for o in s.objects] == ["sofa", "table"]  # merged with the detections
        assert s.src_stamp == pytest.approx(det.src_stamp)
        assert node.info["model"]["standin"] is True and "vlm.model" in node.info["model"]["why"]
    finally:
        node.stop()
        t.join(5)
        det_pub.close()
        sub.close()


def test_http_vlm_node_over_sockets(bus_config):
    srv = FakeVlmServer()
    bus_config["vlm"].update(backend="http", http_url=srv.url, http_model="smolvlm", rate_hz=20.0)
    frames = Publisher("frames", bus_config)
    det_pub = Publisher("detections", bus_config)
    sub = Subscriber("scene", bus_config)
    node = VlmNode(bus_config)
    t = run_node(node)
    det = Detections(frame_id=5, objects=[obj("door", 0.8, 2.0)])
    ids = iter(range(5, 10**6))

    def feed():
        frames.send(Frame(frame_id=next(ids), width=64, height=48, jpeg=jpeg(), src_stamp=time.time()))
        det_pub.send(det)
    try:
        s = wait_scene(sub, feed, lambda s: s.objects)
        assert s.description == "A hallway with a door on the right." and s.standin is False
        assert s.frame_id >= 5 and s.vlm_ms is not None
        body = srv.requests[-1]
        assert body["model"] == "smolvlm" and body["max_tokens"] == 100
        content = body["messages"][0]["content"]
        assert content[0] == {"type": "text", "text": PROMPT}
        assert content[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")
        assert node.info["model"]["backend"] == "http"
    finally:
        node.stop()
        t.join(5)
        for s_ in (frames, det_pub, sub):
            s_.close()
        srv.close()


def test_in_process_smolvlm_on_a_tiny_random_model(bus_config, tmp_path):
    """The default backend (llama: SmolVLM GGUF + mmproj in llama-cpp-python's mtmd
    handler) end to end on a tiny random SmolVLM in the real files: the frame goes in
    as the paper's JPEG data URL, the model's own text comes out on `scene`."""
    import tiny_models

    model, mmproj = tiny_models.smolvlm(tmp_path)
    bus_config["vlm"].update(backend="llama", model=str(model), mmproj=str(mmproj), rate_hz=20.0, n_ctx=512,
                             max_tokens=6, n_threads=1)
    b = backends.LlamaVlm(model, mmproj, n_ctx=512, n_threads=1)
    b.load()
    img = cv2.imdecode(np.frombuffer(jpeg(320, 240), np.uint8), cv2.IMREAD_COLOR)
    req = backends.request(PROMPT, backends.jpeg_data_url(img, 80), 6)
    text = b.describe(req)
    assert isinstance(text, str) and text == b.describe(req)  # greedy: the same answer twice
    other = img.copy()
    other[:] = (255, 255, 255)
    outs = {b.describe(backends.request(PROMPT, backends.jpeg_data_url(o, 80), 6)) for o in (img, other)}
    assert len(outs) == 2  # the image reaches the model: another image, another answer

    frames = Publisher("frames", bus_config)
    sub = Subscriber("scene", bus_config)
    node = VlmNode(bus_config)
    t = run_node(node)
    ids = iter(range(1, 10**6))

    def feed():
        frames.send(Frame(frame_id=next(ids), width=320, height=240, jpeg=jpeg(320, 240), src_stamp=time.time()))
    try:
        s = wait_scene(sub, feed, lambda s: not s.standin, timeout=20.0)
        assert s.description == text and s.frame_id >= 1 and s.vlm_ms > 0
        assert node.info["model"] == {"role": "vlm", "backend": "llama", "path": str(model), "mmproj": str(mmproj),
                                      "standin": False}
    finally:
        node.stop()
        t.join(5)
        frames.close()
        sub.close()
