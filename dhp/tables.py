"""Rich tables for the printed summaries: one constructor, so every table reads alike."""

from __future__ import annotations

from collections.abc import Iterable

from rich.table import Table


def table(title: str, columns: Iterable[str]) -> Table:
    """A table titled ``title`` with right-aligned ``columns`` (numbers line up)."""
    t = Table(title=title)
    for col in columns:
        t.add_column(col, justify="right")
    return t
