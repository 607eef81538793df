"""Generated sections inside hand-written docs pages: a benchmark's table between two markers.

A benchmark writes its figures to a results JSON and renders them into each page that shows
them, between ``<!-- begin generated: NAME -->`` and ``<!-- end generated: NAME -->``; the
text around the markers is the page's own. ``tests/test_icem.py`` checks that each section
is what the script renders from the committed JSON.

Examples:
    >>> page = "intro\\n<!-- begin generated: t -->\\nold\\n<!-- end generated: t -->\\noutro\\n"
    >>> print(replace_section(page, "t", "new table"))
    intro
    <!-- begin generated: t -->
    new table
    <!-- end generated: t -->
    outro
    <BLANKLINE>
    >>> section(page, "t")
    'old'
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["replace_section", "section", "write_section"]


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- begin generated: {name} -->", f"<!-- end generated: {name} -->"


def _span(text: str, name: str) -> re.Match | None:
    begin, end = _markers(name)
    return re.search(re.escape(begin) + r"\n(.*?)\n?" + re.escape(end), text, re.DOTALL)


def section(text: str, name: str) -> str | None:
    """The generated section ``name`` of a page's text (without its markers), or ``None``."""
    m = _span(text, name)
    return None if m is None else m.group(1)


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with section ``name`` replaced by ``body`` (appended at the end if it has none)."""
    begin, end = _markers(name)
    block = f"{begin}\n{body.strip()}\n{end}"
    m = _span(text, name)
    if m is None:
        return text.rstrip("\n") + "\n\n" + block + "\n"
    return text[: m.start()] + block + text[m.end():]


def write_section(page: Path, name: str, body: str) -> None:
    """Rewrites section ``name`` of the markdown file ``page``."""
    page = Path(page)
    page.write_text(replace_section(page.read_text(), name, body))
