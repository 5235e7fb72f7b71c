"""The vlm process (paper: Vision Language Model for Scene Understanding).

At ``vlm.rate_hz`` it takes the newest frame, asks the VLM for a description
with the paper's prompt and message layout (max ``vlm.max_tokens`` tokens),
and publishes ``scene``: the description merged with the newest detections.
Without VLM weights (and no HTTP server configured) it runs the stand-in: a
description built from the detections and depth, marked ``standin`` in the
message, the log and the health info.
"""

from __future__ import annotations

import time

from ..config import resolve_path
from ..decide.llm.base import BackendError
from ..messages import Scene
from ..node import Node
from . import backends, standin

FRESH_S = 2.0  # detections / depth older than this are not merged into a scene


class VlmNode(Node):
    name = "vlm"

    def __init__(self, config: dict, *, ctx=None, health=None, sm=None, scene=None, backend=None):
        super().__init__(config, ctx=ctx, health=health)
        self.vcfg = config["vlm"]
        self.rate_hz = float(self.vcfg["rate_hz"])
        self.sm = self.submaster(["frames", "detections", "depth"], sm)
        self.pub = self.publisher("scene", scene)
        self.backend = backend
        self.standin_why = ""
        self._last_frame_id: int | None = None
        self._last_key: tuple | None = None

    def setup(self) -> None:
        if self.backend is None:
            self.backend, self.standin_why = self._make_backend()
        if self.backend is not None:
            try:
                self.backend.load()
            except Exception as e:
                self.standin_why = f"VLM failed to load: {e}"
                self.backend = None
        if self.backend is None:
            self.log.warning("VLM stand-in in use (scene text built from detections and depth): %s",
                             self.standin_why)
            self.info["model"] = {"role": "vlm", "standin": True, "why": self.standin_why,
                                  "standin_kind": "scene description from detections and depth"}
        else:
            self.info["model"] = {"role": "vlm", **self.backend.info()}
            self.log.info("VLM in use: %s", self.info["model"])

    def _make_backend(self):
        c = self.vcfg
        if c["backend"] == "http":
            return backends.HttpVlm(c["http_url"], c["http_model"], c["http_key"],
                                    float(c["http_timeout_s"])), ""
        if c["backend"] != "llama":
            raise ValueError(f"vlm.backend must be llama or http, got {c['backend']!r}")
        model, mmproj = resolve_path(c["model"]), resolve_path(c["mmproj"])
        missing = [f"{k} {p}" for k, p in (("vlm.model", model), ("vlm.mmproj", mmproj)) if not p.is_file()]
        if missing:
            return None, ("weights not found: " + ", ".join(missing)
                          + "; python scripts/fetch_models.py --only vlm, or vlm.backend: http")
        return backends.LlamaVlm(model, mmproj, int(c["n_ctx"]), int(c["n_threads"])), ""

    def _fresh(self, topic: str):
        sub = self.sm.subs[topic]
        age = sub.age_s()
        return sub.latest if age is not None and age <= FRESH_S else None

    def step(self) -> None:
        self.sm.update(0)
        det, depth = self._fresh("detections"), self._fresh("depth")
        frame = self._fresh("frames")
        t0 = time.perf_counter()
        desc, is_standin, frame_id, src, failed = None, True, -1, None, False
        if self.backend is not None and frame is not None and frame.frame_id != self._last_frame_id:
            self._last_frame_id = frame.frame_id
            try:
                req = backends.request(self.vcfg["prompt"], backends.jpeg_data_url(frame.jpeg, 80),
                                       int(self.vcfg["max_tokens"]))
                desc = self.backend.describe(req)
                is_standin, frame_id, src = False, frame.frame_id, frame.src_stamp
            except (BackendError, ValueError) as e:
                self.count_error("vlm", f"VLM failed on frame {frame.frame_id}: {e}")
                failed = True  # say what perception measured instead of nothing
        if desc is None:
            if self.backend is not None and not failed:
                return  # a real VLM with no new frame: nothing new to say
            key = (det.seq if det else None, depth.seq if depth else None)
            if key == self._last_key or key == (None, None):
                return
            self._last_key = key
            desc = standin.describe(det, depth)
            stamps = [m.src_stamp for m in (det, depth) if m is not None and m.src_stamp]
            src = min(stamps) if stamps else None
            frame_id = det.frame_id if det is not None else (depth.frame_id if depth is not None else -1)
        ms = (time.perf_counter() - t0) * 1000
        self.info["last_ms"] = round(ms, 1)
        self.pub.send(Scene(
            description=desc, frame_id=frame_id, objects=list(det.objects) if det is not None else [],
            standin=is_standin, vlm_ms=round(ms, 2), src_stamp=src,
        ))


def main(config: dict) -> int:
    return VlmNode(config).run()
