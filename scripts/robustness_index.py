"""Write docs/results/robustness/README.md's table from the stats.json of each run below it.

Usage: python scripts/robustness_index.py docs/results/robustness
Each subfolder holds one `pcm reproduce` run's combined stats.json and report.md.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

BEGIN, END = "<!-- table: begin -->", "<!-- table: end -->"


def row(name: str, stats: list[dict]) -> str:
    comps = [c for s in stats for c in s["paper_comparison"]]
    signs = sum((c["ours"]["t"] > 0) == (c["paper"]["t"] > 0) for c in comps)
    at = sum(c["agree"] for c in comps)
    ratios = [c["ratio"] for c in comps]
    band = sum(0.5 <= r <= 2 for r in ratios)
    pairs = [c for s in stats for c in s.get("pairwise", []) if c["agree"] is not None]
    missed = [f"{s['situation'][-1]} {c['metric']}{' ' + c['target'] if c['target'] else ''}"
              for s in stats for c in s["paper_comparison"] if not c["agree"]]
    params = stats[0].get("params") or {}
    return (f"| [{name}]({name}/report.md) | {stats[0]['seed']} | "
            f"{', '.join(f'{k} = {v}' for k, v in params.items()) or 'defaults'} | {signs}/{len(comps)} | "
            f"{at}/{len(comps)} | {statistics.median(ratios):.2f} | {band} | {sum(c['agree'] for c in pairs)}/{len(pairs)} | "
            f"{', '.join(missed) or '-'} |")


def main(folder: Path) -> None:
    lines = [BEGIN, "| run | seed | parameters set | right sign | at the paper's thresholds | median ours / paper |t| "
             "| of 17 within 0.5-2 | adjacent contrasts at p < 0.01 | missed at the thresholds (situation, measure) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for d in sorted(p for p in folder.iterdir() if (p / "stats.json").exists()):
        lines.append(row(d.name, json.loads((d / "stats.json").read_text())))
    lines.append(END)
    readme = folder / "README.md"
    text = readme.read_text()
    head, rest = text.split(BEGIN)
    readme.write_text(head + "\n".join(lines) + rest.split(END, 1)[1])


if __name__ == "__main__":
    main(Path(sys.argv[1]))
