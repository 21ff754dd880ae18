"""What a reproduction's agreement count does not say, from the same stats: the report's 'Read with it'.

Sizes against the paper's, adjacent contrasts that fail, how often each mechanism decides while
the subject moves, how open the emotion reading is, and which defaults are calibrations (read from
the ModelParams descriptions that say so).
"""

from __future__ import annotations

import json

import numpy as np

from pcm_lib.params import ModelParams

MECHANISM_TARGET = 0.2  # share of the subject's decisions a manipulated mechanism should change
THIN_CELL = 50  # a share resting on fewer decisions shows their number


def _share_cell(x) -> str:
    if x is None:
        return "-"
    share, n = x
    text = f"**{share:.2f}**" if share >= MECHANISM_TARGET else f"{share:.2f}"
    return text + (f" ({n})" if n < THIN_CELL else "")


def reading_guide(stats: list[dict]) -> list[str]:
    """What the agreement count does not say, from the same stats: sizes, contrasts, mechanisms, choices."""
    ratios = [c["ratio"] for s in stats for c in s["paper_comparison"] if c.get("ratio") is not None]
    pairs = [c for s in stats for c in s.get("pairwise", []) if c["agree"] is not None]
    lines = ["Read with it:", ""]
    if ratios:
        inside = sum(0.5 <= r <= 2.0 for r in ratios)
        lines.append(f"- Sizes: ours / paper |t| has median {float(np.median(ratios)):.2f} (range {min(ratios):.2f}-"
                     f"{max(ratios):.2f}); {inside} of {len(ratios)} lie within 0.5-2.")
    if pairs:
        tally: dict[str, list[bool]] = {}
        for s in stats:
            for c in s.get("pairwise", []):
                if c["agree"] is not None:
                    tally.setdefault(f"{s['situation']} {c['pair'][0]} -> {c['pair'][1]}", []).append(c["agree"])
        failing = [f"{k} ({sum(v)} of {len(v)})" for k, v in tally.items() if not all(v)]
        lines.append(f"- Adjacent conditions: {sum(c['agree'] for c in pairs)} of {len(pairs)} contrasts agree with "
                     f"the paper's direction at p < 0.01" + (f"; pairs where some do not: {', '.join(failing)}."
                                                             if failing else "."))
    probes = [(s["situation"], m["condition"], r["mechanism"], r["moving"]["share"], r["moving"]["decisions"])
              for s in stats
              for m in s.get("mechanisms", []) for r in m["shares"] if r.get("moving", {}).get("share") is not None]
    if probes:
        reach = sum(p[3] >= MECHANISM_TARGET for p in probes)
        names = list(dict.fromkeys(p[2] for p in probes))
        rows = list(dict.fromkeys((p[0], p[1]) for p in probes))
        cell = {(p[0], p[1], p[2]): p[3:] for p in probes}
        trials = sorted({m["trials"] for s in stats for m in s.get("mechanisms", [])})
        lines += [f"- Mechanisms ({'-'.join(map(str, dict.fromkeys([trials[0], trials[-1]])))} probed "
                  f"trial{'s' if trials[-1] > 1 else ''} per "
                  f"condition): {reach} of {len(probes)} probes change at least {MECHANISM_TARGET:.0%} of the "
                  f"subject's decisions while it moves when the mechanism alone is removed (share per condition; "
                  f"bold: at least {MECHANISM_TARGET:.0%}; '-': the decision does not use it; in brackets the "
                  f"number of decisions where it is under {THIN_CELL}):", "",
                  "  | situation | condition | " + " | ".join(names) + " |",
                  "  " + "| --- " * (2 + len(names)) + "|"]
        for sit, cond in rows:
            lines.append(f"  | {sit} | {cond} | " + " | ".join(_share_cell(cell.get((sit, cond, n))) for n in names)
                         + " |")
        lines.append("")
    vmax = [q["max"] for s in stats for m in s.get("mechanisms", []) for q in m["valence"].values() if q.get("n")]
    cmax = [q["q95"] for s in stats for m in s.get("mechanisms", []) for n, q in m["certainty_mutual"].items()
            if q.get("n") and not n.startswith("agent")]
    if vmax and cmax:
        lines.append(f"- Emotion reading (the probed trials): the largest valence any agent expressed is "
                     f"{max(vmax):.2f}; the 95th "
                     f"percentile of the certainty c_{{s,o,e}} about an object while the two agents see each other is "
                     f"at most {max(cmax):.3f}, and the reading of the other's emotion is weighted by it.")
    def marked(word: str) -> list[str]:
        return [f"{k} = {getattr(ModelParams(), k)}" for k, f in ModelParams.model_fields.items()
                if word in (f.description or "")]

    distinct = {json.dumps(s.get("params") or {}, sort_keys=True) for s in stats}
    overrides = ({s["situation"]: s.get("params") or {} for s in stats} if len(distinct) > 1
                 else (stats[0].get("params") or {}) if stats else {})
    lines.append(f"- Defaults chosen because they made the paper's signs agree (docs/situations.md, 'Calibration'): "
                 f"{', '.join(marked('calibrated')) or 'none'}; chosen in feasibility runs by whether the dp effect "
                 f"appeared (docs/model.md): {', '.join(marked('feasibility')) or 'none'}"
                 + (f"; this run overrides {overrides}." if overrides else "."))
    return lines + [""]
