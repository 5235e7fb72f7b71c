"""One interface for every LLM backend."""

from __future__ import annotations

from dataclasses import dataclass, field


class BackendError(RuntimeError):
    """The backend could not answer (not loaded, server down, timeout)."""


@dataclass
class LlmReply:
    text: str  # the model's text, exactly as produced
    ms: float  # wall time of the call
    prompt_tokens: int = 0  # tokens of the whole prompt
    evaluated_tokens: int = 0  # prompt tokens actually computed (the rest came from the cache)
    output_tokens: int = 0
    extra: dict = field(default_factory=dict)


class LlmBackend:
    """``load()`` once, then ``decide(dynamic_text)`` per decision."""

    name = "base"

    def load(self) -> None:
        raise NotImplementedError

    def decide(self, dynamic: str) -> LlmReply:
        raise NotImplementedError

    def describe(self) -> dict:
        """What is in use, for ``Node.info``."""
        return {"backend": self.name}

    def count_tokens(self, text: str) -> int | None:
        return None

    def close(self) -> None:
        pass


def make_backend(config: dict) -> LlmBackend:
    kind = config["llm"]["backend"]
    if kind == "llama":
        from .llama_backend import LlamaCppBackend

        return LlamaCppBackend.from_config(config)
    if kind == "http":
        from .http_backend import HttpBackend

        return HttpBackend.from_config(config)
    raise ValueError(f"llm.backend must be llama or http, got {kind!r}")
