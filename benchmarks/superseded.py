"""Results pages of earlier configs, kept beside the current one.

When a benchmark's frozen config changes, its results file is copied to ``<page>_<date>.json``
with a ``file`` key (its own name) and a ``superseded`` record (``frozen``: the date of the
config, ``why``, ``by``: the current page), and the current file starts empty. The page scripts
render either from the table alone: :func:`page_head` gives the title and the superseded note,
:func:`results_name` the file the page cites, :func:`analysis_for` the hand-written analysis
named after that file (``benchmarks/analysis/<file>.md``).
"""

from __future__ import annotations

from pathlib import Path

ANALYSES = Path(__file__).resolve().parent / "analysis"


def results_name(table: dict, default: str) -> str:
    """The results file's name: its own ``file`` key (an earlier config's), else ``default``."""
    return table.get("file", default)


def page_head(table: dict, title: str) -> list[str]:
    """The page's title line (``title (<date> config)`` when superseded) and the superseded note."""
    sup = table.get("superseded")
    if not sup:
        return [f"# {title}", ""]
    return [f"# {title} ({sup['frozen']} config)", "",
            f"**Superseded.** {sup['why']} The current page is [{sup['by']}]({sup['by']}).", ""]


def analysis_for(table: dict, default: str) -> str | None:
    """The analysis named after the table's results file, or ``None`` when there is none."""
    path = ANALYSES / f"{Path(results_name(table, default)).stem}.md"
    return path.read_text() if path.exists() else None
