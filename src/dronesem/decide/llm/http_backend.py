"""Any OpenAI-compatible chat-completions server: llama-server, Ollama
(``http://host:11434/v1``), vLLM, a hosted API. The model can then run on a
remote GPU while the drone's link stays on the laptop.

The answer is constrained with ``response_format`` (a JSON schema); servers
that ignore it still go through the same parser and clamps. The static
instructions come first in every request, so servers with prompt caching
(llama-server's ``cache_prompt``, Ollama, vLLM's prefix caching) reuse them.
"""

from __future__ import annotations

import json
import socket
import time
import urllib.error
import urllib.request

from ..output import SCHEMA
from . import prompt as prompt_mod
from .base import BackendError, LlmBackend, LlmReply


def chat_url(base: str) -> str:
    base = base.rstrip("/")
    return base if base.endswith("/chat/completions") else base + "/chat/completions"


def post_json(url: str, body: dict, key: str, timeout_s: float) -> dict:
    data = json.dumps(body).encode("utf-8")
    req = urllib.request.Request(url, data=data, method="POST")
    req.add_header("Content-Type", "application/json")
    if key:
        req.add_header("Authorization", f"Bearer {key}")
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:
            payload = resp.read()
    except urllib.error.HTTPError as e:
        detail = e.read()[:200].decode("utf-8", "replace")
        raise BackendError(f"{url} answered HTTP {e.code}: {detail}") from None
    except (urllib.error.URLError, socket.timeout, TimeoutError, ConnectionError) as e:
        reason = getattr(e, "reason", e)
        raise BackendError(f"cannot reach {url}: {reason}; is the server running (llm.http_url)?") from None
    try:
        return json.loads(payload)
    except json.JSONDecodeError:
        raise BackendError(f"{url} did not answer JSON: {payload[:80]!r}") from None


class HttpBackend(LlmBackend):
    name = "http"

    def __init__(self, url: str, model: str, key: str = "", *, max_tokens: int = 48,
                 temperature: float = 0.0, timeout_s: float = 1.5, extra: dict | None = None,
                 example: bool = True, input_form: str = "paper"):
        self.url = chat_url(url)
        self.model = model
        self.key = key
        self.max_tokens = max_tokens
        self.temperature = temperature
        self.timeout_s = timeout_s
        self.extra = dict(extra or {})
        self.example = example
        self.input_form = input_form  # the answer is always the paper's JSON here (response_format)

    @classmethod
    def from_config(cls, config: dict) -> "HttpBackend":
        c = config["llm"]
        return cls(c["http_url"], c["http_model"], c["http_key"], max_tokens=c["max_tokens"],
                   temperature=c["temperature"], timeout_s=config["orchestrator"]["llm_timeout_s"],
                   extra=c["http_extra"], example=c["example"], input_form=c.get("input", "paper"))

    def load(self) -> None:
        """Nothing to load; the first decision shows whether the server is there."""

    def request_body(self, dynamic: str) -> dict:
        body = {
            "model": self.model,
            "messages": prompt_mod.messages(dynamic, example=self.example, input_form=self.input_form),
            "max_tokens": self.max_tokens,
            "temperature": self.temperature,
            "response_format": {
                "type": "json_schema",
                "json_schema": {"name": "drone_command", "strict": True, "schema": SCHEMA},
            },
        }
        body.update(self.extra)
        return body

    def decide(self, dynamic: str) -> LlmReply:
        t0 = time.perf_counter()
        out = post_json(self.url, self.request_body(dynamic), self.key, self.timeout_s)
        ms = (time.perf_counter() - t0) * 1000
        try:
            text = out["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise BackendError(f"{self.url}: no choices[0].message.content in the answer") from None
        usage = out.get("usage") or {}
        return LlmReply(
            text=text if isinstance(text, str) else json.dumps(text), ms=ms,
            prompt_tokens=int(usage.get("prompt_tokens") or 0),
            evaluated_tokens=int(usage.get("prompt_tokens") or 0),
            output_tokens=int(usage.get("completion_tokens") or 0),
        )

    def describe(self) -> dict:
        return {"backend": self.name, "url": self.url, "model": self.model, "standin": False}
