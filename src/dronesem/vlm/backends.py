"""VLM backends: SmolVLM GGUF + mmproj in process (llama-cpp-python's mtmd
chat handler) and any OpenAI-compatible server. Both take the paper's message
layout: one user message whose content is the text prompt and the frame as a
JPEG (quality 80) base64 data URL."""

from __future__ import annotations

import base64
import time
from pathlib import Path

import cv2
import numpy as np

from ..decide.llm.base import BackendError
from ..decide.llm.http_backend import chat_url, post_json


def jpeg_data_url(jpeg_or_bgr: bytes | np.ndarray, quality: int = 80) -> str:
    """The paper's U_image: decode, re-encode as JPEG at ``quality``, base64 data URL."""
    if isinstance(jpeg_or_bgr, (bytes, bytearray, memoryview)):
        img = cv2.imdecode(np.frombuffer(jpeg_or_bgr, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("frame is not a decodable JPEG")
    else:
        img = jpeg_or_bgr
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def messages(prompt: str, data_url: str) -> list[dict]:
    """M_msg,k of the paper: [{"role": "user", "content": [text, image_url]}]."""
    return [{
        "role": "user",
        "content": [
            {"type": "text", "text": prompt},
            {"type": "image_url", "image_url": {"url": data_url}},
        ],
    }]


def request(prompt: str, data_url: str, max_tokens: int) -> dict:
    """M_k of the paper: {"max_tokens": m, "messages": ...}."""
    return {"max_tokens": int(max_tokens), "messages": messages(prompt, data_url)}


class LlamaVlm:
    name = "llama"

    def __init__(self, model: Path, mmproj: Path, n_ctx: int = 4096, n_threads: int = 2):
        self.model, self.mmproj = Path(model), Path(mmproj)
        self.n_ctx, self.n_threads = n_ctx, n_threads
        self.llm = None

    def load(self) -> None:
        from llama_cpp import Llama
        from llama_cpp.llama_chat_format import MTMDChatHandler

        for p, key in ((self.model, "vlm.model"), (self.mmproj, "vlm.mmproj")):
            if not p.is_file():
                raise BackendError(f"VLM file not found: {p}; set {key}")
        handler = MTMDChatHandler(clip_model_path=str(self.mmproj), verbose=False)
        self.llm = Llama(model_path=str(self.model), chat_handler=handler, n_ctx=self.n_ctx,
                         n_threads=self.n_threads, verbose=False)

    def describe(self, req: dict) -> str:
        out = self.llm.create_chat_completion(messages=req["messages"], max_tokens=req["max_tokens"],
                                              temperature=0.0)
        return (out["choices"][0]["message"]["content"] or "").strip()

    def info(self) -> dict:
        return {"backend": self.name, "path": str(self.model), "mmproj": str(self.mmproj), "standin": False}


class HttpVlm:
    name = "http"

    def __init__(self, url: str, model: str, key: str = "", timeout_s: float = 10.0):
        self.url, self.model, self.key, self.timeout_s = chat_url(url), model, key, timeout_s

    def load(self) -> None:
        pass

    def describe(self, req: dict) -> str:
        body = {"model": self.model, "temperature": 0.0, **req}
        t0 = time.perf_counter()
        out = post_json(self.url, body, self.key, self.timeout_s)
        self.last_ms = (time.perf_counter() - t0) * 1000
        try:
            return (out["choices"][0]["message"]["content"] or "").strip()
        except (KeyError, IndexError, TypeError):
            raise BackendError(f"{self.url}: no choices[0].message.content in the answer") from None

    def info(self) -> dict:
        return {"backend": self.name, "url": self.url, "model": self.model, "standin": False}
