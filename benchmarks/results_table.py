"""Rewrite the README's short results table from a benchmark's ``results.json``.

The table sits between ``<!-- results-table:start -->`` and ``<!-- results-table:end -->``:
per tier, the IQM held IAE [m s] and (success rate) of the reference rows and of every learned
row that is not one seed of an aggregated group; "off" marks a learned row whose residual was
off (the tier's N outside the policy's training sizes: the reference alone)::

    python benchmarks/results_table.py runs/benchmark-v1/results.json README.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from baselines.benchmark import OFF_LABEL

START, END = "<!-- results-table:start -->", "<!-- results-table:end -->"
SHORT = {
    "PPC + RSIOP (paper)": "paper PPC",
    "PPC + RSIOP (guarded)": "guarded PPC",
    "PPC + oracle (bound)": "oracle bound",
}


def table(rows: list[dict]) -> str:
    """The Markdown table of ``rows`` (a benchmark's results.json)."""
    grouped = {s for r in rows for s in r.get("seeds", ())}
    rows = [r for r in rows if r["policy"] not in grouped]
    tiers = list(dict.fromkeys(r["tier"] for r in rows))
    pols = list(dict.fromkeys(r["policy"].removesuffix(OFF_LABEL) for r in rows))
    names = [SHORT.get(p, p.replace("residual RL: ", "RL ")) for p in pols]
    lines = ["| tier | " + " | ".join(names) + " |", "|---" * (len(pols) + 1) + "|"]
    for t in tiers:
        cells = []
        for p in pols:
            r = next(
                (r for r in rows if r["tier"] == t and r["policy"].removesuffix(OFF_LABEL) == p),
                None,
            )
            if r is None:  # a specialist: no row on the other tiers
                cells.append("")
                continue
            s = r["summary"]
            off = " off" if r["policy"].endswith(OFF_LABEL) else ""
            cells.append(f"{s['iae_held_total']['iqm']:.0f} ({s['success']['mean']:.2f}){off}")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    rows = json.loads(Path(argv[0]).read_text())
    readme = Path(argv[1])
    text = readme.read_text()
    a, b = text.index(START) + len(START), text.index(END)
    readme.write_text(text[:a] + "\n" + table(rows) + "\n" + text[b:])
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
