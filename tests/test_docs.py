"""The repository documents itself: no file cites a design document or a folder
outside the repository, and every "docs/architecture.md §N" names a section
that exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT / "docs" / "architecture.md"
SKIP_DIRS = {".git", ".venv", "runs", "__pycache__", ".pytest_cache", ".hypothesis", "build", "node_modules"}
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".json", ".txt", ".c", ".h", ".ino", ".cpp",
                 ".properties", ".cfg", ".ini", ".sh", ""}
# Built from pieces so that this file does not match itself.
FORBIDDEN = ("DESIGN" + ".md", "DESIGN" + " §", ".." + "/shared")


def repo_text_files() -> list[Path]:
    out = []
    for p in ROOT.rglob("*"):
        rel = p.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        if p.is_file() and (p.suffix in TEXT_SUFFIXES or p.name == "Makefile") and p.stat().st_size < 2_000_000:
            out.append(p)
    return out


def test_no_file_cites_the_external_design_document_or_shared_folder():
    bad = []
    for p in repo_text_files():
        try:
            text = p.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if any(f in line for f in FORBIDDEN):
                bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not bad, "cite docs/architecture.md instead:\n" + "\n".join(bad)


def test_architecture_sections_cited_exist():
    sections = {int(m) for m in re.findall(r"^## (\d+)\. ", ARCH.read_text(encoding="utf-8"), flags=re.M)}
    assert sections == set(range(1, max(sections) + 1)), "sections are numbered 1..N without gaps"
    cite = re.compile(r"docs/architecture\.md\s+(?:§|section )(\d+)")
    bad = []
    for p in repo_text_files():
        try:
            text = p.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        for n in cite.findall(text):
            if int(n) not in sections:
                bad.append(f"{p.relative_to(ROOT)}: §{n}")
    assert not bad, "citations of sections that do not exist:\n" + "\n".join(bad)


def test_readme_points_to_the_architecture_document():
    assert "docs/architecture.md" in (ROOT / "README.md").read_text(encoding="utf-8")
