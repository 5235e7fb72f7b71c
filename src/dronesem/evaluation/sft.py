"""Training sequences for fine-tuning the decision LLM (scripts/finetune_llm.py).

A sequence is the token list the llama backend evaluates for a decision,
built the same way (``decide/llm/llama_backend.py``): the chat template's text
before J_k (special tokens parsed), J_k's tokens, the template's text after J_k
(the generation prompt), then the answer as the backend's decoder writes it:

- ``answer="levels"`` (``llm.constrain: levels``): four digit tokens, each
  label value's nearest level (``decide.output.LEVELS``);
- ``answer="json"`` (``forced``): ``{"output":{"vx":`` as one piece, each
  number one token per character, and each key literal (``,"vy":``) as its own
  piece.

J_k is rendered in ``input_form`` (``llm.input``) from the scene file's paper
JSON. The loss is on the answer only.
"""

from __future__ import annotations

import json

from ..decide.output import KEYS, PREFIX, levels_text
from ..decide.structured_input import render_text
from ..decide.llm import prompt as prompt_mod

SENTINEL = "\u0000J_K\u0000"
LITERALS = tuple(f',"{k}":' for k in KEYS[1:]) + ("}}",)
IGNORE = -100


def number_text(v: float) -> str:
    """A label's number as the model writes it: the shortest form of the
    rounded value, at least one decimal (0.0, -0.14, 0.5)."""
    s = json.dumps(float(v) + 0.0)
    return s if "." in s else s + ".0"


def answer_text(label: dict) -> str:
    return PREFIX + "".join(number_text(label[k]) + LITERALS[i] for i, k in enumerate(KEYS))


class Formatter:
    """``tokens(j_text, label)`` -> (input_ids, labels) for one scene."""

    def __init__(self, tokenizer, prompt: str = "short", example: bool = False, input_form: str = "paper",
                 answer: str = "json"):
        if answer not in prompt_mod.ANSWERS:
            raise ValueError(f"answer must be one of {', '.join(prompt_mod.ANSWERS)}, got {answer!r}")
        self.tok = tokenizer
        self.input_form, self.answer = input_form, answer
        text = tokenizer.apply_chat_template(prompt_mod.messages(SENTINEL, example=example, prompt=prompt,
                                                                 input_form=input_form, answer=answer),
                                             tokenize=False, add_generation_prompt=True)
        static, suffix = text.split(SENTINEL, 1)
        self.static = self._ids(static)
        self.suffix = self._ids(suffix)
        self.prefix = self._ids(PREFIX)
        self.literals = [self._ids(lit) for lit in LITERALS]

    def _ids(self, text: str) -> list[int]:
        return list(self.tok(text, add_special_tokens=False)["input_ids"]) if text else []

    def answer_ids(self, label: dict) -> list[int]:
        if self.answer == "levels":
            return [t for d in levels_text(label) for t in self._ids(d)]
        ids = list(self.prefix)
        for i, k in enumerate(KEYS):
            for ch in number_text(label[k]):
                ids += self._ids(ch)
            ids += self.literals[i]
        return ids

    def tokens(self, j_text: str, label: dict) -> tuple[list[int], list[int]]:
        prompt = self.static + self._ids(render_text(j_text, self.input_form)) + self.suffix
        answer = self.answer_ids(label)
        return prompt + answer, [IGNORE] * len(prompt) + answer
