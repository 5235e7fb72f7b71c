"""Decisions: the protective shield, the structured LLM input, the policies
(LLM and rule) and the orchestrator process that turns them into commands."""
