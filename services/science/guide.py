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
CALIBRATION_SEEDS = (0, 1, 2)  # the seeds of the sweeps that chose the calibrated defaults (docs/situations.md)


def _share_cell(x) -> str:
    if x is None:
        return "-"
    share, n = x
    text = f"**{share:.2f}**" if share >= MECHANISM_TARGET else f"{share:.2f}"
    return text + (f" ({n})" if n < THIN_CELL else "")


def reading_guide(stats: list[dict]) -> list[str]:
    """What the agreement count does not say, from the same stats: sizes, contrasts, mechanisms, choices."""
    return ["Read with it:", "", *_provenance(stats), *_sizes(stats), *_contrasts(stats), *_mechanisms(stats),
            *_emotion_reading(stats), _choices(stats), ""]


def _provenance(stats: list[dict]) -> list[str]:
    v = next((s["versions"] for s in stats if s.get("versions")), None)
    if v is None:
        made = "- Made by code whose commit the run did not record."
    elif v.get("pcm_commit"):
        made = (f"- Made by pcm {v.get('pcm')} at commit {v['pcm_commit'][:12]}"
                + (" with local changes to tracked files" if v.get("pcm_dirty") else "") + ".")
    else:
        made = f"- Made by pcm {v.get('pcm')} outside a git checkout (commit unknown)."
    seeds = sorted({s["seed"] for s in stats if s.get("seed") is not None})
    inside = [x for x in seeds if x in CALIBRATION_SEEDS]
    if not seeds:
        return [made]
    where = ("one of the seeds the calibrated defaults were chosen on" if inside else
             "not one of the seeds the calibrated defaults were chosen on")
    return [made + f" Seed {', '.join(map(str, seeds))}: {where} ({', '.join(map(str, CALIBRATION_SEEDS))}; "
            "docs/situations.md, 'Calibration')" + ("; read its count as in-sample, and the runs on seeds used for "
                                                     "no choice in docs/results/robustness/." if inside else ".")]


def _sizes(stats: list[dict]) -> list[str]:
    ratios = [c["ratio"] for s in stats for c in s["paper_comparison"] if c.get("ratio") is not None]
    if not ratios:
        return []
    inside = sum(0.5 <= r <= 2.0 for r in ratios)
    return [f"- Sizes: ours / paper |t| has median {float(np.median(ratios)):.2f} (range {min(ratios):.2f}-"
            f"{max(ratios):.2f}); {inside} of {len(ratios)} lie within 0.5-2."]


def _contrasts(stats: list[dict]) -> list[str]:
    tally: dict[str, list[bool]] = {}  # pair -> agreement of each of its contrasts with a paper direction
    for s in stats:
        for c in s.get("pairwise", []):
            if c["agree"] is not None:
                tally.setdefault(f"{s['situation']} {c['pair'][0]} -> {c['pair'][1]}", []).append(c["agree"])
    if not tally:
        return []
    failing = [f"{k} ({sum(v)} of {len(v)})" for k, v in tally.items() if not all(v)]
    agree, total = sum(map(sum, tally.values())), sum(map(len, tally.values()))
    # with two conditions the one adjacent pair is the trend itself: its contrasts repeat the effects' tests
    twice = [s["situation"] for s in stats if len(s.get("pairwise", [])) and
             len({tuple(c["pair"]) for c in s["pairwise"]}) == 1]
    return [f"- Adjacent conditions: {agree} of {total} contrasts agree with the paper's direction at p < 0.01"
            + (f"; pairs where some do not: {', '.join(failing)}" if failing else "")
            + (f"; in {' and '.join(twice)} (two conditions) the contrasts are the reported effects' own tests, "
               "counted again at p < 0.01." if twice else ".")]


def _mechanisms(stats: list[dict]) -> list[str]:
    cell = {(s["situation"], m["condition"], r["mechanism"]): (r["moving"]["share"], r["moving"]["decisions"])
            for s in stats for m in s.get("mechanisms", []) for r in m["shares"]
            if r.get("moving", {}).get("share") is not None}
    if not cell:
        return []
    reach = sum(share >= MECHANISM_TARGET for share, _ in cell.values())
    names = list(dict.fromkeys(k[2] for k in cell))
    rows = list(dict.fromkeys(k[:2] for k in cell))
    trials = sorted({m["trials"] for s in stats for m in s.get("mechanisms", [])})
    probed = str(trials[0]) if trials[0] == trials[-1] else f"{trials[0]}-{trials[-1]}"
    lines = [f"- Mechanisms ({probed} probed trial{'s' if trials[-1] > 1 else ''} per "
             f"condition): {reach} of {len(cell)} probes change at least {MECHANISM_TARGET:.0%} of the "
             f"subject's decisions while it moves when the mechanism alone is removed (share per condition; "
             f"bold: at least {MECHANISM_TARGET:.0%}; '-': the decision does not use it; in brackets the "
             f"number of decisions where it is under {THIN_CELL}):", "",
             "  | situation | condition | " + " | ".join(names) + " |",
             "  " + "| --- " * (2 + len(names)) + "|"]
    lines += [f"  | {sit} | {cond} | " + " | ".join(_share_cell(cell.get((sit, cond, n))) for n in names) + " |"
              for sit, cond in rows]
    return lines + [""]


def _emotion_reading(stats: list[dict]) -> list[str]:
    probed = [m for s in stats for m in s.get("mechanisms", [])]
    vmax = [q["max"] for m in probed for q in m["valence"].values() if q.get("n")]
    # certainty about objects: the entities that express no valence
    cq95 = [q["q95"] for m in probed for n, q in m["certainty_mutual"].items() if q.get("n") and n not in m["valence"]]
    if not (vmax and cq95):
        return []
    return [f"- Emotion reading (the probed trials): the largest valence any agent expressed is {max(vmax):.2f}; "
            f"the 95th percentile of the certainty c_{{s,o,e}} about an object while the two agents see each other "
            f"is at most {max(cq95):.3f}, and the reading of the other's emotion is weighted by it."]


def _choices(stats: list[dict]) -> str:
    def marked(word: str) -> list[str]:
        return [f"{k} = {getattr(ModelParams(), k)}" for k, f in ModelParams.model_fields.items()
                if word in (f.description or "")]

    distinct = {json.dumps(s.get("params") or {}, sort_keys=True) for s in stats}
    overrides = ({s["situation"]: s.get("params") or {} for s in stats} if len(distinct) > 1
                 else (stats[0].get("params") or {}) if stats else {})
    return (f"- Defaults chosen because they made the paper's signs agree (docs/situations.md, 'Calibration'): "
            f"{', '.join(marked('calibrated')) or 'none'}; chosen in feasibility runs by whether the dp effect "
            f"appeared (docs/model.md): {', '.join(marked('feasibility')) or 'none'}"
            + (f"; this run overrides {overrides}." if overrides else "."))
