"""Plain-text tables for a terminal or a pipe: names whole, figures never broken.

A terminal (or an explicit ``COLUMNS``) gets a table fitted to its width: optional columns are
left out, last-named first, until it fits, and a line under the table names what was left out;
the title and the notes under the table wrap at the width, between words. A pipe or a file gets
the whole table, as wide as it needs, with unwrapped title and notes and no padding at line ends.
Nothing is ever folded inside a cell: a table that cannot fit is printed whole.
"""

from __future__ import annotations

import os
import shutil
import sys
import textwrap
from collections.abc import Sequence
from typing import IO

__all__ = ["output_width", "render", "wrap"]

GAP = "  "


def output_width(stream: IO[str] | None = None) -> int | None:
    """The width to fit (columns) when ``stream`` (default stdout) is a terminal or ``COLUMNS``
    is set; None for a pipe or a file (then the table is as wide as it needs)."""
    stream = sys.stdout if stream is None else stream
    env = os.environ.get("COLUMNS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        return shutil.get_terminal_size((80, 24)).columns
    return None


def wrap(text: str, width: int | None, indent: str = "") -> list[str]:
    """``text`` wrapped at ``width`` between words (never inside a name or at a hyphen); one
    line when ``width`` is None."""
    if width is None:
        return [(indent + text).rstrip()]
    return textwrap.wrap(text, width=max(20, width), initial_indent=indent, subsequent_indent=indent + "  ",
                         break_long_words=False, break_on_hyphens=False) or [""]


def _widths(header: list[list[str]], rows: list[list[str]]) -> list[int]:
    return [max([len(x) for x in h] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]


def render(title: str, header: Sequence[str], rows: Sequence[Sequence[str]], notes: Sequence[str] = (),
           width: int | None = None, text_columns: int = 1, optional: Sequence[int] = (),
           what: dict[int, str] | None = None, rule_after: Sequence[int] = (),
           hint: str = "a wider terminal or --markdown shows them") -> str:
    """The table as text. ``header`` cells may hold several lines (``\\n``, bottom-aligned);
    the first ``text_columns`` columns are left-aligned, the others right-aligned.
    ``width``: fit to it (see the module); ``optional``: indices of the columns that may be left
    out, in the order they go; ``what``: how to name a left-out column (default its header);
    ``rule_after``: row indices followed by a rule (a total below its parts); ``hint``: where
    the left-out columns can be seen."""
    heads = [h.split("\n") for h in header]
    body = [list(r) for r in rows]
    keep = list(range(len(heads)))
    dropped: list[str] = []
    if width is not None:
        for i in optional:
            w = _widths([heads[j] for j in keep], [[r[j] for j in keep] for r in body])
            if sum(w) + len(GAP) * (len(w) - 1) <= width:
                break
            keep.remove(i)
            dropped.append((what or {}).get(i, " ".join(x for x in heads[i] if x)))
    heads = [heads[j] for j in keep]
    body = [[r[j] for j in keep] for r in body]
    left = [j < text_columns for j in keep]
    w = _widths(heads, body)
    depth = max(len(h) for h in heads)
    heads = [[""] * (depth - len(h)) + h for h in heads]

    def line(cells: Sequence[str]) -> str:
        return GAP.join(c.ljust(n) if lft else c.rjust(n) for c, n, lft in zip(cells, w, left)).rstrip()

    out = wrap(title, width) if title else []
    out += [line([h[d] for h in heads]) for d in range(depth)]
    rule = GAP.join("-" * n for n in w)
    out.append(rule)
    for i, r in enumerate(body):
        out.append(line(r))
        if i in rule_after and i < len(body) - 1:
            out.append(rule)
    extra = list(notes)
    if dropped:
        extra.insert(0, f"left out to fit {width} columns: {', '.join(dropped)} ({hint})")
    for n in extra:
        out += wrap(n, width)
    return "\n".join(out) + "\n"
