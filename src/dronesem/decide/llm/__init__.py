"""LLM backends behind one interface (``base.LlmBackend``): llama.cpp in
process and any OpenAI-compatible HTTP server."""

from .base import BackendError, LlmBackend, LlmReply, make_backend

__all__ = ["BackendError", "LlmBackend", "LlmReply", "make_backend"]
