"""Class size priors for the 3D boxes: one table in ``configs/priors.yaml``.

Sizes are [h, w, l] in millimetres in the file and in metres in code. A class
is looked up case-insensitively through its synonyms ("couch" -> "sofa",
"dining table" -> "table"); plants and people are sized by rule from their
image height instead of by a fixed prior (docs/architecture.md §5).
"""

from __future__ import annotations

import os
import re

from ..config import ConfigError, read_yaml, resolve_path

RULES = ("prior", "plant", "person", "generic")

_SPACES = re.compile(r"[\s_\-]+")


def normalise_name(name: str) -> str:
    """Lower case, with '-', '_' and runs of spaces as one space."""
    return _SPACES.sub(" ", str(name).strip().lower()).strip()


class Priors:
    """The size table: ``get(name)`` in metres, ``rule(name)`` for the sizing rule."""

    def __init__(
        self,
        sizes_mm: dict[str, list[float]] | None = None,
        rules: dict[str, str] | None = None,
        synonyms: dict[str, str] | None = None,
        source: str = "<memory>",
    ) -> None:
        self.source = source
        self._sizes: dict[str, tuple[float, float, float]] = {}
        self._rules: dict[str, str] = {}
        self._synonyms: dict[str, str] = {}
        for name, size in (sizes_mm or {}).items():
            self._sizes[normalise_name(name)] = _size_m(size, f"sizes_mm.{name}", source)
        for name, rule in (rules or {}).items():
            if rule not in ("plant", "person"):
                raise ConfigError(
                    f"priors file {source!r}: key 'rules.{name}' must be 'plant' or 'person', "
                    f"got {rule!r}"
                )
            self._rules[normalise_name(name)] = rule
        for name, target in (synonyms or {}).items():
            if not isinstance(target, str):
                raise ConfigError(
                    f"priors file {source!r}: key 'synonyms.{name}' must name a class, "
                    f"got {target!r}"
                )
            self._synonyms[normalise_name(name)] = normalise_name(target)
        # Lookups run per detection per frame: cache name -> (canonical, rule, size).
        self._cache: dict[str, tuple[str, str, tuple[float, float, float] | None]] = {}

    @classmethod
    def load(cls, path: str | os.PathLike) -> Priors:
        data = read_yaml(
            resolve_path(path), "priors file", shown=str(path),
            missing="set calibration.priors to a size table (configs/priors.yaml is the default)",
            expect="a mapping with key 'sizes_mm'",
        )
        unknown = set(data) - {"sizes_mm", "rules", "synonyms"}
        if unknown:
            raise ConfigError(
                f"priors file {str(path)!r}: unknown key {min(unknown)!r}; "
                "known keys: sizes_mm, rules, synonyms"
            )
        for key in ("sizes_mm", "rules", "synonyms"):
            if data.get(key) is not None and not isinstance(data[key], dict):
                raise ConfigError(f"priors file {str(path)!r}: key {key!r} must be a mapping")
        return cls(data.get("sizes_mm"), data.get("rules"), data.get("synonyms"), source=str(path))

    def canonical(self, class_name: str) -> str:
        return self._lookup(class_name)[0]

    def rule(self, class_name: str) -> str:
        """'prior', 'plant', 'person' or 'generic' (no prior, no rule)."""
        return self._lookup(class_name)[1]

    def get(self, class_name: str) -> tuple[float, float, float] | None:
        """The [h, w, l] prior in metres, or None for rule-sized and unknown classes."""
        return self._lookup(class_name)[2]

    def __contains__(self, class_name: str) -> bool:
        return self.get(class_name) is not None

    def names(self) -> list[str]:
        return sorted(set(self._sizes) | set(self._rules))

    def _lookup(self, class_name: str) -> tuple[str, str, tuple[float, float, float] | None]:
        hit = self._cache.get(class_name)
        if hit is not None:
            return hit
        name = normalise_name(class_name)
        name = self._synonyms.get(name, name)
        if name in self._rules:
            hit = (name, self._rules[name], None)
        elif name in self._sizes:
            hit = (name, "prior", self._sizes[name])
        else:
            hit = (name, "generic", None)
        if len(self._cache) < 4096:
            self._cache[class_name] = hit
        return hit


def _size_m(size, key: str, source: str) -> tuple[float, float, float]:
    ok = (
        isinstance(size, (list, tuple))
        and len(size) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in size)
    )
    if not ok:
        raise ConfigError(
            f"priors file {source!r}: key {key!r} must be [h, w, l] in mm "
            f"(three positive numbers), got {size!r}"
        )
    return (size[0] / 1000.0, size[1] / 1000.0, size[2] / 1000.0)
