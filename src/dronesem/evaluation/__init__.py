"""Offline evaluation: the LLM's decisions on held-out scenes (``llm_eval``),
the scenes themselves (``scenes``) and their labels (``teacher``);
docs/architecture.md §12."""
