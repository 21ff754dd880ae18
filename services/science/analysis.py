"""From metrics.csv (and mechanisms.csv) to stats.json, figures and report.md — nothing else is read.

``pcm report DIR`` calls this on an existing experiment, so a user can restyle
or re-analyse without re-running.  The paper's reported effects come from the
scenario files (``paper_effects``); the statistics are ``pcm_lib.stats``.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from pcm_lib.beliefs import in_field
from pcm_lib.mechanisms import DESCRIPTIONS, MECHANISMS
from pcm_lib.moves import MoveSet
from pcm_lib.params import ModelParams
from pcm_lib.scenario import build, condition_order
from pcm_lib.stats import END_WINDOW, linear_trend, mean_and_se, pairwise_contrast, t_ratio

from ..runtime.deployment import load_simulated
from .guide import MECHANISM_TARGET

GO = 3
METRICS = ("fe", "valence", "aa_move", "aa_look", "ja")
LABELS = {"fe": "FE", "valence": "valence", "aa_move": "AA move (m)", "aa_look": "AA look", "ja": "JA"}


def load_metrics(path: Path) -> dict[str, dict]:
    """metrics.csv: situation -> {"columns", "conditions": {cond: {trial: {col: array over iterations}}}}."""
    return load_table(path)


def _scenario_for(situation: str, scenario: str | None = None):
    return load_simulated(scenario or situation)


def effects(sit_data: dict, order: list[str], targets: list[str]) -> list[dict]:
    out = []
    conds = sit_data["conditions"]
    for metric in METRICS:
        for target in ([None] if metric in ("fe", "valence") else targets):
            col = metric if target is None else f"{metric}_{target}"
            ends = {}
            for c in order:
                vals = []
                for tr in conds.get(c, {}).values():
                    it = tr["iteration"]
                    mask = (it >= END_WINDOW[0]) & (it <= END_WINDOW[1])
                    vals.append(float(np.mean(tr[col][mask])))
                ends[c] = np.array(vals)
            trend = linear_trend(ends, order)
            out.append({"metric": metric, "target": target, "conditions": order, "t": trend.t, "df": trend.df,
                        "p": trend.p, "end_means": trend.end_means})
    return out


def agrees(paper_t: float, ours: dict) -> bool:
    """Same sign, and p < 0.001 for the paper's strong effects (|t| > 10), p < 0.05 otherwise."""
    alpha = 1e-3 if abs(paper_t) > 10 else 0.05
    return bool(np.sign(ours["t"]) == np.sign(paper_t) and ours["p"] < alpha)


def analyse_situation(sit_data: dict, situation: str, out: Path, seed: int | None = None,
                      scenario: str | None = None, params: dict | None = None, mech: dict | None = None,
                      versions: dict | None = None, model_params: dict | None = None) -> dict:
    """stats.json, figures and report.md of one situation.

    ``params``: the ModelParams overrides the experiment ran with (for the
    field of view of the stories); ``mech``: its mechanisms.csv, if probed;
    ``versions``, ``model_params``: what produced the trials and every ModelParams field they ran
    with (one dict, or one per condition where conditions differ), as experiment.json recorded them
    (None for a run that did not record them).
    """
    sc = _scenario_for(situation, scenario)
    order = [c for c in condition_order(sc) if c in sit_data["conditions"]]
    targets = list(sc.targets)
    trials = min(len(v) for v in sit_data["conditions"].values())
    stats = {"situation": situation, "trials": trials, "seed": seed, "params": dict(params or {}),
             "effects": effects(sit_data, order, targets)}
    compared = []
    for pe in sc.paper_effects:
        ours = next(e for e in stats["effects"] if e["metric"] == pe.metric and e["target"] == pe.target)
        compared.append({"metric": pe.metric, "target": pe.target, "paper": {"t": pe.t, "df": pe.df, "p": pe.p},
                         "ours": {k: ours[k] for k in ("t", "df", "p")}, "agree": agrees(pe.t, ours),
                         "ratio": t_ratio(ours["t"], pe.t)})
    stats["paper_comparison"] = compared
    predicted = []
    for pr in sc.model_predictions:
        ours = next(e for e in stats["effects"] if e["metric"] == pr.metric and e["target"] == pr.target)
        predicted.append({"metric": pr.metric, "target": pr.target, "sign": pr.sign, "why": pr.why,
                          "ours": {k: ours[k] for k in ("t", "df", "p")},
                          "as_predicted": bool(np.sign(ours["t"]) == pr.sign and ours["p"] < 0.05)})
    stats["model_predictions"] = predicted
    if len(order) >= 2 and trials >= 2:
        stats["pairwise"] = pairwise(sit_data, order, targets, sc.paper_effects)
    setup = build(sc, order[0], dict(params or {}))
    stats["model_params"], stats["versions"] = model_params, versions
    names = list(setup.scene.names)
    if "agent1_x" in sit_data["columns"] and "agent2_x" in sit_data["columns"]:
        liked = {t: float(setup.specs[1].prefs[1][names.index(t)]) for t in targets}
        stats["stories"] = stories(sit_data, order, targets, setup.scene.params, liked, mech)
    if mech is not None:
        stats["mechanisms"] = mechanism_summary(mech, order, names, names[: setup.scene.n_agents],
                                                MoveSet.from_params(setup.scene.params).names)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    figures(sit_data, situation, order, targets, out / "figures", sc.paths)
    if stats.get("mechanisms"):
        mechanism_figure(stats["mechanisms"], situation, out / "figures")
    (out / "report.md").write_text(report_section(stats, sc.description))
    return stats


def _name(metric: str, target: str | None) -> str:
    return metric + (f" {target}" if target else "")


def _effect_cells(stats: dict, c: dict) -> tuple[str, str]:
    """An effect's name and its end means (ours), for the report's tables."""
    e = next(e for e in stats["effects"] if e["metric"] == c["metric"] and e["target"] == c["target"])
    return _name(c["metric"], c["target"]), ", ".join(f"{k} {v:.4g}" for k, v in e["end_means"].items())


def _paper_table(stats: dict) -> list[str]:
    """The effects the paper reports, ours beside them."""
    lines: list[str] = []
    lines += ["| effect | paper t (df), p | ours t (df), p | ours / paper \\|t\\| | end means (ours) | agree |",
              "| --- | --- | --- | --- | --- | --- |"]
    for c in stats["paper_comparison"]:
        name, means = _effect_cells(stats, c)
        lines.append(f"| {name} | {c['paper']['t']:+.2f} ({c['paper']['df']}), {c['paper']['p']:.3g} | "
                     f"{c['ours']['t']:+.2f} ({c['ours']['df']}), {c['ours']['p']:.3g} | "
                     f"{c.get('ratio', float('nan')):.2f} | {means} | {'yes' if c['agree'] else '**no**'} |")
    n_ok = sum(c["agree"] for c in stats["paper_comparison"])
    lines += ["", f"{n_ok} of {len(stats['paper_comparison'])} reported effects agree.", ""]
    return lines


def _predicted_table(stats: dict, predicted: list[dict]) -> list[str]:
    """The effects the scenario file says the model predicts (not the paper's)."""
    lines: list[str] = []
    lines += ["Effects the model predicts (declared in the scenario file; **not from the paper**): the sign "
              "of t, as predicted if p < 0.05.", "",
              "| effect | predicted sign | ours t (df), p | end means (ours) | as predicted |",
              "| --- | --- | --- | --- | --- |"]
    for c in predicted:
        name, means = _effect_cells(stats, c)
        lines.append(f"| {name} | {'+' if c['sign'] > 0 else '-'} | {c['ours']['t']:+.2f} ({c['ours']['df']}), "
                     f"{c['ours']['p']:.3g} | {means} | {'yes' if c['as_predicted'] else '**no**'} |")
    n_ok = sum(c["as_predicted"] for c in predicted)
    lines += ["", f"{n_ok} of {len(predicted)} predicted effects came out as predicted.", ""]
    return lines


def _other_trends(stats: dict, predicted: list[dict]) -> list[str]:
    """The end-state trends no prediction covers (a scenario without the paper's effects)."""
    lines: list[str] = []
    shown = {(c["metric"], c["target"]) for c in predicted}
    rest = [e for e in stats["effects"] if (e["metric"], e["target"]) not in shown]
    if rest:
        lines += ["Other end-state trends (no prediction declared):", "",
                  "| effect | ours t (df), p | end means (ours) |", "| --- | --- | --- |"]
        for e in rest:
            name, means = _effect_cells(stats, e)
            lines.append(f"| {name} | {e['t']:+.2f} ({e['df']}), {e['p']:.3g} | {means} |")
        lines.append("")
    return lines


def _pairwise_table(stats: dict) -> list[str]:
    """Adjacent conditions' contrasts."""
    lines: list[str] = []
    lines += [f"Adjacent conditions (end states; t and p of the two-sample test, Cohen's d; 'expected' is the "
              f"sign of the paper's trend for the metric, agreement at p < {PAIR_ALPHA}):", "",
              "| pair | metric | means | t (df) | p | d | expected | agree |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in stats["pairwise"]:
        exp = "" if c["paper_sign"] is None else ("+" if c["paper_sign"] > 0 else "-")
        ok = "" if c["agree"] is None else ("yes" if c["agree"] else "**no**")
        lines.append(f"| {c['pair'][0]} -> {c['pair'][1]} | {_name(c['metric'], c['target'])} | "
                     f"{c['means'][0]:.4g} -> {c['means'][1]:.4g} | {c['t']:+.2f} ({c['df']}) | {c['p']:.3g} | "
                     f"{c['d']:+.2f} | {exp} | {ok} |")
    lines.append("")
    return lines


def _mechanism_tables(stats: dict) -> list[str]:
    """The mechanism probes: decisions changed, valence and certainty, late moves, preferences."""
    lines: list[str] = []
    mech = stats["mechanisms"]
    lines += [f"Mechanisms ({mech[0]['trials']} probed trials per condition): the share of the subject's free "
              f"decisions whose first move is no longer a best first move when the mechanism alone is "
              f"removed and the recorded decision re-planned (iterations {EARLY[0]}-{EARLY[1]} / "
              f"{LATE[0]}-{LATE[1]}, and while moving: from {EARLY[0]}, in each stretch between the scene's "
              f"holds, up to the subject's last move there that changed its pose (a stretch without one "
              f"counts whole); number of decisions).", "",
              "| condition | mechanism removed | share 4-30 | share 31-70 | share while moving |",
              "| --- | --- | --- | --- | --- |"]
    for m in mech:
        for r in m["shares"]:
            cells = []
            for w in ("early", "late", "moving"):
                x = r.get(w, {"share": None})
                cells.append("-" if x["share"] is None else f"{x['share']:.2f} ({x['decisions']})")
            lines.append(f"| {m['condition']} | {r['description']} | " + " | ".join(cells) + " |")
    lines += ["", "Expressed valence (all iterations; min / median / max) and certainty c_{s,o,e} of the "
              "subject about the other while the two see each other (median / 95th percentile / max):", "",
              "| condition | valence " + " | valence ".join(mech[0]["valence"]) + " | mutual sight | "
              + " | ".join(f"c {n}" for n, q in mech[0]["certainty_mutual"].items() if n != "agent2") + " |",
              "| --- " * (2 + len(mech[0]["valence"]) + sum(n != "agent2" for n in mech[0]["certainty_mutual"]))
              + "|"]
    for m in mech:
        v = " | ".join(f"{q['min']:+.3f} / {q['median']:+.3f} / {q['max']:+.3f}" for q in m["valence"].values())
        cs = " | ".join("-" if not q["n"] else f"{q['median']:.3f} / {q['q95']:.3f} / {q['max']:.3f}"
                        for n, q in m["certainty_mutual"].items() if n != "agent2")
        lines.append(f"| {m['condition']} | {v} | {m['mutual_share']:.2f} | {cs} |")
    lines += ["", f"Moves of the subject's free decisions in iterations {LATE[0]}-{LATE[1]} (shares) and the share "
              "of them the world blocked:", "",
              "| condition | " + " | ".join(mech[0]["late_moves"]) + " | blocked |",
              "| --- " * (2 + len(mech[0]["late_moves"])) + "|"]
    for m in mech:
        lines.append(f"| {m['condition']} | " + " | ".join(f"{x:.2f}" for x in m["late_moves"].values())
                     + f" | {m['late_blocked']:.2f} |")
    lines += ["", "Preferences over the run (mean over probed trials at iterations 1 / 15 / 30 / 50 / 70): "
              "the subject's own p_{s,s,e} and the one it attributes to the other p_{s,o,e}:", "",
              "| condition | preference | " + " | ".join(n for n in mech[0]["preferences"]["own_pref"]
                                                      if not n.startswith("agent")) + " |",
              "| --- | --- |" + " --- |" * sum(not n.startswith("agent") for n in mech[0]["preferences"]["own_pref"])]
    for m in mech:
        for prefix, label in (("own_pref", "own"), ("other_pref", "attributed to the other")):
            cells = [" / ".join(f"{x:.3f}" for x in q["mean_at"].values())
                     for n, q in m["preferences"][prefix].items() if not n.startswith("agent")]
            lines.append(f"| {m['condition']} | {label} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def _stories_table(stats: dict) -> list[str]:
    """The paper's stories as numbers."""
    lines: list[str] = []
    st = stats["stories"]
    tg = list(st[0]["targets"])
    lines += ["The paper's stories as numbers (means over trials; 'go' is iteration 3):", "",
              "| condition | no target in view at the end | last step: subject / other (iteration) "
              "| path length (m) | iterations in the other's field "
              "| agents' distance go -> end (m) | "
              + " | ".join(f"closest to {t} / straight line (m), detours" for t in tg) + " | "
              + " | ".join(f"other to {t} (its pref) go -> end (m)" for t in tg)
              + " | FE peak above go (iteration; share of trials with a rise) "
              "| valence dip below go (iteration; share of trials with a dip) |",
              "| --- " * (8 + 2 * len(tg)) + "|"]
    for s_ in st:
        lines.append(
            f"| {s_['condition']} | {s_['away_from_all']:.2f} | {s_['last_step_iteration']['agent1']:.1f} / "
            f"{s_['last_step_iteration']['agent2']:.1f} | {s_['path_length_m']:.3f} | "
            f"{s_['iterations_in_other_field']:.1f} | {s_['agents_distance_m']['go']:.3f} -> "
            f"{s_['agents_distance_m']['end']:.3f} | "
            + " | ".join(f"{x['closest_m']:.3f} / {x['straight_line_m']:.3f}, {x['detour_share']:.2f}"
                         for x in s_["targets"].values()) + " | "
            + " | ".join(f"({x['other_pref']:.2g}) {x['go_m']:.3f} -> {x['end_m']:.3f}"
                         for x in s_["other_targets"].values()) + " | "
            + f"{s_['fe_transient']['size']:+.4f} ({s_['fe_transient']['iteration']}; "
              f"{s_['fe_transient']['trials_with_one']:.2f} of trials) | "
            + f"{s_['valence_transient']['size']:+.4f} ({s_['valence_transient']['iteration']}; "
              f"{s_['valence_transient']['trials_with_one']:.2f} of trials) |")
    lines.append("")
    return lines


def report_section(stats: dict, description: str = "") -> str:
    """A situation's section of report.md from its stats: each table where the stats hold its data."""
    lines = [f"## {stats['situation']}: {description}", "",
             f"{stats['trials']} trials per condition, seed {stats['seed']}; conditions in order "
             f"{', '.join(stats['effects'][0]['conditions'])}; end state = mean over iterations "
             f"{END_WINDOW[0]}-{END_WINDOW[1]}; t of the linear trend (GLM)."
             + (f" Parameters changed: {', '.join(f'{k} = {v}' for k, v in stats['params'].items())}."
                if stats.get("params") else ""), ""]

    predicted = stats.get("model_predictions", [])
    if stats["paper_comparison"]:
        lines += _paper_table(stats)
    if predicted:
        lines += _predicted_table(stats, predicted)
    if not stats["paper_comparison"]:
        lines += _other_trends(stats, predicted)
    if stats.get("pairwise"):
        lines += _pairwise_table(stats)
    if stats.get("mechanisms"):
        lines += _mechanism_tables(stats)
    if stats.get("stories"):
        lines += _stories_table(stats)
    lines += [f"![panel b](figures/{stats['situation']}_paths.png)", "",
              f"![panel c](figures/{stats['situation']}_timecourses.png)", ""]
    if stats.get("mechanisms"):
        lines += [f"![mechanisms](figures/{stats['situation']}_mechanisms.png)", ""]
    return "\n".join(lines)


def _representative(conds: dict, cond: str, col: str) -> int:
    """The trial whose end-state ``col`` is the median of the condition."""
    ends = {t: float(np.mean(tr[col][tr["iteration"] >= END_WINDOW[0]])) for t, tr in conds[cond].items()}
    med = np.median(list(ends.values()))
    return min(ends, key=lambda t: (abs(ends[t] - med), t))


OTHER_COLOURS = ("tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")


def _agent_styles(trial: dict) -> list[tuple[str, str, str, str | None]]:
    """(agent, colour, label, colour map) of every agent with a pose in the metrics, the subject first.

    With one other: S (subject) in blues, O (other) in oranges; with several, O2, O3, ...
    each in a colour of its own (the colour map only for the first two).
    """
    agents = sorted((c[: -len("_x")] for c in trial if c.startswith("agent") and c.endswith("_x")),
                    key=lambda a: int(a[len("agent"):]) if a[len("agent"):].isdigit() else 0)
    styles = [("agent1", "tab:blue", "S (subject)", "Blues")]
    others = [a for a in agents if a != "agent1"]
    for i, a in enumerate(others):
        label = "O (other)" if len(others) == 1 else f"O{a[len('agent'):]} ({a})"
        styles.append((a, OTHER_COLOURS[i % len(OTHER_COLOURS)], label, "Oranges" if i == 0 else None))
    return styles


def mechanism_figure(mechanisms: list[dict], situation: str, out: Path) -> None:
    """Bars: per mechanism and condition, the share of the subject's decisions it changes (4-30, while moving).

    The dashed line is ``guide.MECHANISM_TARGET``, what a mechanism the paper manipulates should reach; a mechanism a
    condition's decisions do not use has no bar there.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    names = list(dict.fromkeys(r["mechanism"] for m in mechanisms for r in m["shares"]))
    conds = [m["condition"] for m in mechanisms]
    colours = plt.get_cmap("viridis")(np.linspace(0.1, 0.85, len(conds)))
    width = 0.8 / max(len(conds), 1)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), constrained_layout=True, sharey=True)
    for ax, (window, title) in zip(axes, (("early", f"iterations {EARLY[0]}-{EARLY[1]}"),
                                           ("moving", "while the subject moves"))):
        for k, (m, colour) in enumerate(zip(mechanisms, colours)):
            rows = {r["mechanism"]: r.get(window, {}) for r in m["shares"]}
            xs = [i for i, n in enumerate(names) if rows.get(n, {}).get("share") is not None]
            ax.bar([x - 0.4 + (k + 0.5) * width for x in xs], [rows[names[x]]["share"] for x in xs], width,
                   color=colour, label=m["condition"])
        ax.axhline(MECHANISM_TARGET, ls="--", color="0.4", lw=0.8)
        ax.set_xticks(range(len(names)), [n.replace("_", " ") for n in names], rotation=20, ha="right")
        ax.set_ylim(0, 1.15)
        ax.set_yticks(np.linspace(0, 1, 6))
        ax.set_title(title)
        ax.grid(alpha=0.25, axis="y")
    axes[0].set_ylabel("share of decisions changed")
    axes[1].legend(title="condition", loc="upper left", ncol=len(conds))
    fig.suptitle(f"{situation}: decisions whose first move changes with one mechanism removed "
                 f"({mechanisms[0]['trials']} probed trials per condition)")
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{situation}_mechanisms.{ext}", dpi=150)
    plt.close(fig)


def figures(sit_data: dict, situation: str, order: list[str], targets: list[str], out: Path,
            paths: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    conds = sit_data["conditions"]
    colours = plt.get_cmap("viridis")(np.linspace(0.1, 0.85, len(order)))
    target = targets[0] if targets else None

    # panel c: time courses, mean and standard error per condition
    panels = [("fe", None), ("valence", None)] + [(m, target) for m in ("aa_move", "aa_look", "ja")]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, (metric, tgt) in zip(axes.flat, panels):
        col = metric if tgt is None else f"{metric}_{tgt}"
        for c, colour in zip(order, colours):
            trials = list(conds[c].values())
            it = trials[0]["iteration"]
            mean, se = mean_and_se(np.stack([tr[col] for tr in trials]))
            ax.plot(it, mean, color=colour, label=c, lw=1.6)
            ax.fill_between(it, mean - se, mean + se, color=colour, alpha=0.25, lw=0)
        ax.axvline(GO, ls="--", color="0.4", lw=0.8)
        for x in END_WINDOW:
            ax.axvline(x, ls=":", color="0.4", lw=0.8)
        ax.set_xlabel("iteration")
        ax.set_ylabel(LABELS[metric] + (f" ({tgt})" if tgt else ""))
        ax.grid(alpha=0.25)
    axes.flat[-1].axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    axes.flat[-1].legend(handles, labels, title="condition", loc="center")
    fig.suptitle(f"{situation}: subject, mean ± s.e. over {len(next(iter(conds.values())))} trials "
                 f"(go at {GO}, end window {END_WINDOW[0]}-{END_WINDOW[1]})")
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{situation}_timecourses.{ext}", dpi=150)
    plt.close(fig)

    # panel b: paths of both agents in the two contrasting conditions the paper shows
    contrast = [c for c in (paths or [order[0], order[-1]]) if c in conds]
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), constrained_layout=True, sharex=True, sharey=True)
    col = f"aa_move_{target}" if target else "fe"
    trial = _representative(conds, contrast[-1], col)
    for ax, c in zip(axes, contrast):
        tr = conds[c][trial]
        for agent, colour, label, cmap in _agent_styles(tr):
            x, y, th = tr[f"{agent}_x"], tr[f"{agent}_y"], tr[f"{agent}_theta"]
            ax.plot(x, y, "-", color=colour, lw=1, alpha=0.6)
            if cmap:
                ax.scatter(x, y, c=np.linspace(0.2, 1, len(x)), cmap=cmap, s=10, zorder=3)
            else:
                ax.scatter(x, y, color=colour, alpha=np.linspace(0.2, 1, len(x)), s=10, zorder=3)
            step = max(1, len(x) // 8)
            ax.quiver(x[::step], y[::step], np.cos(th[::step]), np.sin(th[::step]), color=colour, scale=25,
                      width=0.004, zorder=4, label=label)
            ax.annotate(label.split()[0], (x[0], y[0]), textcoords="offset points", xytext=(-10, 6), color=colour)
        for tgt, colour in zip(targets, ("tab:green", "tab:red")):
            cx, cy = tr[f"{tgt}_x"], tr[f"{tgt}_y"]
            moved = np.flatnonzero(np.hypot(np.diff(cx), np.diff(cy)) > 1e-9)
            phases = [0] + [int(i) + 1 for i in moved]
            for k, i in enumerate(phases):
                ax.scatter(cx[i], cy[i], marker="s", s=90, color=colour, alpha=1.0 if k == len(phases) - 1 else 0.35,
                           edgecolor="k", zorder=5)
                ax.annotate(f"{tgt}" + (f" from it. {int(tr['iteration'][i])}" if k else ""),
                            (cx[i], cy[i]), textcoords="offset points", xytext=(8, 6 - 12 * k), fontsize=8)
        ax.set_title(f"{c} (trial {trial})")
        ax.set_aspect("equal")
        ax.grid(alpha=0.25)
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{situation}: paths; arrows show headings every few iterations")
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{situation}_paths.{ext}", dpi=150)
    plt.close(fig)


def rebuild(directory: Path) -> list[dict]:
    """``pcm report DIR``: stats, figures and reports from DIR/metrics.csv (or its subfolders)."""
    directory = Path(directory)
    found = sorted(directory.glob("*/metrics.csv")) if not (directory / "metrics.csv").exists() else [
        directory / "metrics.csv"]
    if not found:
        raise FileNotFoundError(f"no metrics.csv in {directory} or its subfolders")
    all_stats = []
    for path in found:
        meta_path = path.parent / "experiment.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {"runs": []}
        data = load_metrics(path)
        mech_path = path.parent / "mechanisms.csv"
        mech = load_table(mech_path) if mech_path.exists() else {}
        for sit, sit_data in data.items():
            run = next((r for r in meta["runs"] if r["situation"] == sit), {})
            all_stats.append(analyse_situation(sit_data, sit, path.parent, run.get("seed"), run.get("scenario"),
                                               run.get("params"), mech.get(sit), run.get("versions"),
                                               run.get("model_params") or run.get("model_params_by_condition")))
    return all_stats


# --- pairwise contrasts, magnitudes, mechanisms and the paper's stories --------------------

PAIR_METRICS = ("aa_move", "aa_look", "valence", "fe")
PAIR_ALPHA = 0.01
EARLY, LATE = (4, 30), (31, 70)  # iteration windows of the mechanism shares


def _ends(sit_data: dict, cond: str, col: str) -> np.ndarray:
    vals = []
    for tr in sit_data["conditions"].get(cond, {}).values():
        it = tr["iteration"]
        vals.append(float(np.mean(tr[col][(it >= END_WINDOW[0]) & (it <= END_WINDOW[1])])))
    return np.array(vals)


def pairwise(sit_data: dict, order: list[str], targets: list[str], paper: list) -> list[dict]:
    """Every adjacent pair of conditions: t, p, Cohen's d of the end states, and the sign the paper implies.

    The implied sign of a metric is the sign of the paper's linear trend over the
    same order (None where the paper reports no effect for it).
    """
    out = []
    for a, b in zip(order, order[1:]):
        for metric in PAIR_METRICS:
            for target in ([None] if metric in ("fe", "valence") else targets):
                col = metric if target is None else f"{metric}_{target}"
                c = pairwise_contrast(_ends(sit_data, a, col), _ends(sit_data, b, col))
                pe = next((e for e in paper if e.metric == metric and e.target == target), None)
                sign = None if pe is None else int(np.sign(pe.t))
                out.append({"pair": [a, b], "metric": metric, "target": target, "t": c.t, "df": c.df, "p": c.p,
                            "d": c.d, "means": [c.mean_a, c.mean_b], "paper_sign": sign,
                            "agree": None if sign is None else bool(np.sign(c.t) == sign and c.p < PAIR_ALPHA)})
    return out


def load_table(path: Path) -> dict[str, dict]:
    """A per-iteration CSV (metrics.csv, mechanisms.csv) by situation, condition and trial; empty cells are NaN.

    situation -> {"columns", "conditions": {cond: {trial: {col: array over iterations, in iteration order}}}}.
    """
    data: dict[str, dict] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = [c for c in reader.fieldnames if c not in ("situation", "condition", "trial")]
        rows: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
        for r in reader:
            rows[r["situation"]][r["condition"]][int(r["trial"])].append(
                [float(r[c]) if r[c] != "" else np.nan for c in cols])
    for sit, conds in rows.items():
        data[sit] = {"columns": cols, "conditions": {
            cond: {t: dict(zip(cols, np.array(sorted(v, key=lambda x: x[0])).T)) for t, v in sorted(trials.items())}
            for cond, trials in conds.items()}}
    return data


def _quantiles(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0}
    q = np.quantile(x, [0.0, 0.05, 0.5, 0.95, 1.0])
    return {"n": int(len(x)), "min": float(q[0]), "q05": float(q[1]), "median": float(q[2]), "q95": float(q[3]),
            "max": float(q[4]), "mean": float(x.mean())}


def _while_moving(tr: dict, move_names: tuple[str, ...]) -> np.ndarray:
    """The subject's free decisions while it is still choosing a path, stretch by stretch.

    A stretch is a run of free iterations from EARLY[0] on between the scene's holds (situation
    files script them; the reset of a false-belief scene starts a new stretch).  Within a
    stretch the window ends at the subject's last effective move there: any move but 'stay'
    that the world did not block (a turn is never blocked; with ``turn_deg`` 0 a turn counts
    though it leaves the pose).  What follows is standing: it stays or pushes against what it
    reached, or against nothing.  A stretch in which the subject never makes an effective move
    counts whole: standing still is then all it chooses there.  Iterations are in order.
    """
    it, free = tr["iteration"], (tr["held"] == 0) & (tr["iteration"] >= EARLY[0])
    effective = free & (tr["move"] != move_names.index("stay")) & (tr["blocked"] == 0)
    mask = np.zeros(len(it), dtype=bool)
    edges = np.diff(np.concatenate([[0], free.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):  # stretch [a, b)
        moved = np.flatnonzero(effective[a:b])
        mask[a:a + moved[-1] + 1 if moved.size else b] = True
    return mask


def mechanism_summary(mech: dict, order: list[str], names: list[str], agents: list[str],
                      move_names: tuple[str, ...]) -> list[dict]:
    """Per condition: the share of the subject's free decisions each mechanism changes (two windows),
    the expressed valences, certainty c_{s,o,e} while the two agents see each other, and the
    preferences over the run."""
    out = []
    for cond in order:
        trials = list(mech["conditions"].get(cond, {}).values())
        if not trials:
            continue
        entry = {"condition": cond, "trials": len(trials), "shares": [], "valence": {}, "certainty_mutual": {},
                 "preferences": {}}
        windows = {label: ([lo, hi], [(tr["iteration"] >= lo) & (tr["iteration"] <= hi) & (tr["held"] == 0)
                                      for tr in trials]) for label, (lo, hi) in (("early", EARLY), ("late", LATE))}
        windows["moving"] = ([EARLY[0], "the last effective move of each stretch between holds"],
                             [_while_moving(tr, move_names) for tr in trials])
        for m in MECHANISMS:
            col = f"mech_{m}"
            row = {"mechanism": m, "description": DESCRIPTIONS[m]}
            for label, (window, masks) in windows.items():
                vals = np.concatenate([tr[col][mask] for tr, mask in zip(trials, masks)])
                vals = vals[np.isfinite(vals)]
                row[label] = {"window": window, "decisions": int(len(vals)),
                              "share": float(vals.mean()) if len(vals) else None}
            if row["early"]["decisions"] or row["late"]["decisions"]:
                entry["shares"].append(row)
        for a in agents:
            entry["valence"][a] = _quantiles(np.concatenate([tr[f"valence_{a}"] for tr in trials]))
        for n in names:
            c = np.concatenate([tr[f"c_{n}"][tr["mutual"] == 1] for tr in trials])
            entry["certainty_mutual"][n] = _quantiles(c)
        entry["mutual_share"] = float(np.mean(np.concatenate([tr["mutual"] for tr in trials])))
        late = [(tr["iteration"] >= LATE[0]) & (tr["held"] == 0) for tr in trials]
        moves = np.concatenate([tr["move"][m] for tr, m in zip(trials, late)]).astype(int)
        entry["late_moves"] = {name: float(np.mean(moves == i)) for i, name in enumerate(move_names)}
        entry["late_blocked"] = float(np.mean(np.concatenate([tr["blocked"][m] for tr, m in zip(trials, late)])))
        marks = [1, 15, 30, 50, 70]
        for prefix in ("own_pref", "other_pref"):
            entry["preferences"][prefix] = {}
            for n in names:
                stack = np.stack([tr[f"{prefix}_{n}"] for tr in trials])
                it = trials[0]["iteration"]
                at = {str(k): float(stack[:, it == k].mean()) for k in marks if (it == k).any()}
                entry["preferences"][prefix][n] = {"mean_at": at, "min": float(stack.min()), "max": float(stack.max())}
        out.append(entry)
    return out


def _segment_distance(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> float:
    ab = p1 - p0
    t = float(np.clip(np.dot(c - p0, ab) / max(float(np.dot(ab, ab)), 1e-18), 0.0, 1.0))
    return float(np.linalg.norm(p0 + t * ab - c))


def stories(sit_data: dict, order: list[str], targets: list[str], params: ModelParams,
            other_prefs: dict[str, float], mech: dict | None = None) -> list[dict]:
    """The paper's narrative, measured the same way in every condition (subject = agent1, other = agent2).

    - away_from_all: share of trials whose last pose has no target in the subject's horizontal field;
    - per target: the path's closest approach vs the straight line from start to end, and the share of
      trials whose path keeps more than 1 cm further away than that line (a detour);
    - path length; iterations the subject spends in the other's field (4-70);
    - the last iteration at which each agent's position changed (when motion ends);
    - distance between the agents at iteration 3 and at the end; the other's distance to each target
      (with the preference the other has for it) at iteration 3 and at the end;
    - transients of the mean time course after the go (iteration 3): FE's peak above its iteration-3
      value, valence's trough below it, each with its iteration.
    """
    out = []
    for cond in order:
        trials = list(sit_data["conditions"].get(cond, {}).values())
        if not trials:
            continue
        it = trials[0]["iteration"]
        go = it == GO
        after = it > GO
        s = {"condition": cond, "trials": len(trials), "targets": {}, "other_targets": {}}
        away, lengths, in_view, dist0, dist1 = [], [], [], [], []
        last_moved = {"agent1": [], "agent2": []}
        for tr in trials:
            for ag, lst in last_moved.items():
                moved = np.flatnonzero(np.hypot(np.diff(tr[f"{ag}_x"]), np.diff(tr[f"{ag}_y"])) > 1e-9)
                lst.append(int(it[moved[-1]]) if len(moved) else GO)
            pose = np.stack([tr["agent1_x"], tr["agent1_y"], tr["agent1_theta"]], axis=1)
            other = np.stack([tr["agent2_x"], tr["agent2_y"], tr["agent2_theta"]], axis=1)
            seen = [bool(in_field(pose[-1], np.array([tr[f"{t}_x"][-1], tr[f"{t}_y"][-1]]), params)) for t in targets]
            away.append(not any(seen))
            lengths.append(float(np.sum(np.hypot(np.diff(pose[:, 0]), np.diff(pose[:, 1])))))
            in_view.append(int(np.sum(in_field(other[after], pose[after, :2], params))))
            dist0.append(float(np.hypot(*(pose[go, :2] - other[go, :2])[0])))
            dist1.append(float(np.hypot(*(pose[-1, :2] - other[-1, :2]))))
        s["away_from_all"] = float(np.mean(away))
        s["last_step_iteration"] = {ag: float(np.mean(v)) for ag, v in last_moved.items()}
        s["path_length_m"] = float(np.mean(lengths))
        s["iterations_in_other_field"] = float(np.mean(in_view))
        s["agents_distance_m"] = {"go": float(np.mean(dist0)), "end": float(np.mean(dist1))}
        for t in targets:
            closest, line, detour, o0, o1 = [], [], [], [], []
            for tr in trials:
                xy = np.stack([tr["agent1_x"], tr["agent1_y"]], axis=1)
                c = np.array([tr[f"{t}_x"][0], tr[f"{t}_y"][0]])
                d = np.hypot(*(xy - c).T)
                closest.append(float(d.min()))
                line.append(_segment_distance(xy[0], xy[-1], c))
                detour.append(closest[-1] > line[-1] + 0.01)
                oc = np.array([tr[f"{t}_x"], tr[f"{t}_y"]]).T
                od = np.hypot(tr["agent2_x"] - oc[:, 0], tr["agent2_y"] - oc[:, 1])
                o0.append(float(od[go][0]))
                o1.append(float(od[-1]))
            s["targets"][t] = {"closest_m": float(np.mean(closest)), "straight_line_m": float(np.mean(line)),
                               "detour_share": float(np.mean(detour))}
            s["other_targets"][t] = {"other_pref": other_prefs.get(t), "go_m": float(np.mean(o0)),
                                     "end_m": float(np.mean(o1))}
        for col, sign in (("fe", 1), ("valence", -1)):
            mean = np.mean(np.stack([tr[col] for tr in trials]), axis=0)
            base = float(mean[go][0])
            k = int(np.argmax(sign * mean[after]))
            rise = sign * (float(mean[after][k]) - base)
            per_trial = [bool(np.max(sign * (tr[col][after] - tr[col][go][0])) > 1e-9) for tr in trials]
            s[f"{col}_transient"] = {"at_go": base, "extreme": float(mean[after][k]), "iteration": int(it[after][k]),
                                     "size": rise, "trials_with_one": float(np.mean(per_trial))}
        if mech is not None and cond in mech["conditions"]:
            fe_o = np.mean(np.stack([tr["fe_other"] for tr in mech["conditions"][cond].values()]), axis=0)
            s["other_fe_mean"] = {"go": float(fe_o[GO - 1]), "end": float(fe_o[-1])}
        out.append(s)
    return out
