"""The generated blocks of the scaling results page, rebuilt from scaling_tables.md.

``scaling_charts.py --page docs/results/scaling.md`` and ``docs/generate.py``
both fill the two blocks of docs/results/scaling.md, each between a pair
of HTML comments that Markdown does not show:

* ``<!-- scaling-tables:begin -->`` ... ``<!-- scaling-tables:end -->``:
  Table II and Table IV extended, the compound changes at the trigger, the
  means against N and the median cost per seed with its fitted exponents;
* ``<!-- sizing:begin -->`` ... ``<!-- sizing:end -->``: the cluster sizing
  table and the line that says what it was extrapolated from.

Everything between a pair is replaced; the text around it is the page's
own and is never touched. A missing or unbalanced pair, or a section
missing from scaling_tables.md, is a ValueError naming it, and the page is
then not written. :func:`update_page` works for any marker name
(docs/generate.py uses it for its other blocks too).
"""
from __future__ import annotations

import re

__all__ = ["page_blocks", "update_page", "MARKERS", "PAGE"]

MARKERS = ("scaling-tables", "sizing")
#: the heading of the optional section of the measures along the loading
APPROACH = "The approach to failure (snapshots from the loading start to the trigger; medians, with the number of packings)"
#: the page that holds the two blocks, relative to the repository
PAGE = "docs/results/scaling.md"


def _section(md: str, title: str) -> str:
    m = re.search(r"^## " + re.escape(title) + r"\n\n(.*?)(?=\n## |\Z)", md, re.S | re.M)
    if m is None:
        raise ValueError(f"scaling_tables.md has no section '## {title}'")
    return m.group(1).strip("\n")


def _table(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if line.startswith("|"))


def page_blocks(md: str) -> dict:
    """{marker: Markdown text} of the two blocks, from scaling_tables.md's text."""
    kinds = _table(_section(md, "Kinds of status change at the trigger")).splitlines()
    cost = _section(md, "Cost per seed (median wall time, s, as run)")
    fits = "\n".join(line for line in cost.splitlines() if line.startswith("- "))
    tables = "\n\n".join([
        "Table II extended (count/total and the 68 % Wilson interval; the paper's counts in the last row):",
        _table(_section(md, "Mechanisms (Table II extended)")),
        "Table IV extended (mean nontrivial null modes per packing at t_trigger - 0.2, at the trigger, at + 0.2):",
        _table(_section(md, "Nontrivial null modes (Table IV extended)")),
        "Compound status changes at the trigger:",
        "\n".join(kinds[:2] + [line for line in kinds if line.startswith("| compound ")]),
        "Mean +- standard error (number of packings with the value):",
        _table(_section(md, "Trigger, growth rate, localisation")),
        *(["The approach to failure, from the snapshots between the loading start and the trigger (medians; the "
           "number of packings analysed with it in brackets):", _table(_section(md, APPROACH))]
          if "## " + APPROACH in md else []),
        "Median wall time per seed (s), as run (the costs are discussed below):",
        _table(cost), fits])
    sizing = _section(md, "Sizing for a cluster (per seed, extrapolated)")
    basis = re.search(r"From [0-9.e+-]+ us per grain-step \(the largest N measured\) and [0-9.e+-]+ steps per "
                      r"seed \(the median\)\.", sizing)
    if basis is None:
        raise ValueError("scaling_tables.md: the sizing section does not say what it is extrapolated from")
    return {"scaling-tables": tables, "sizing": _table(sizing) + "\n\n" + basis.group(0)}


def update_page(page: str, blocks: dict) -> str:
    """``page`` with the text between each pair of markers replaced by ``blocks[marker]``."""
    for name, text in blocks.items():
        begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
        if page.count(begin) != 1 or page.count(end) != 1 or page.index(begin) > page.index(end):
            raise ValueError(f"the page needs exactly one {begin} followed by one {end}")
        i, j = page.index(begin) + len(begin), page.index(end)
        page = page[:i] + "\n" + text.strip("\n") + "\n" + page[j:]
    return page
