"""Keeps each experiment's part of docs/results.md up to date without touching the rest of the file."""

from __future__ import annotations

import re
from pathlib import Path

from vibr_learner.training.run_dir import write_text_atomic

REPO = Path(__file__).resolve().parents[1]
RESULTS_MD = REPO / "docs" / "results.md"


def update_section(key: str, body: str, path: Path = RESULTS_MD, after: str | None = None) -> Path:
    """Replaces the text between ``<!-- key:begin -->`` and ``<!-- key:end -->`` in ``path`` with
    ``body``, atomically. A block not there yet goes right after the section ``after`` when that
    one is there (a summary beside what it summarizes), else at the end."""
    begin, end = f"<!-- {key}:begin -->", f"<!-- {key}:end -->"
    block = f"{begin}\n{body.strip()}\n{end}"
    text = path.read_text(encoding="utf-8") if path.exists() else "# Results\n"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.DOTALL)
    anchor = f"<!-- {after}:end -->" if after else None
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    elif anchor and anchor in text:
        at = text.index(anchor) + len(anchor)
        text = text[:at] + "\n\n" + block + text[at:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    write_text_atomic(path, text)
    return path
