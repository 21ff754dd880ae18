"""From metrics.csv to stats.json, figures and report.md — nothing else is read.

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

from pcm_lib.scenario import BUILTIN, condition_order, load_scenario
from pcm_lib.stats import END_WINDOW, linear_trend, mean_and_se

GO = 3
METRICS = ("fe", "valence", "aa_move", "aa_look", "ja")
LABELS = {"fe": "FE", "valence": "valence", "aa_move": "AA move (m)", "aa_look": "AA look", "ja": "JA"}


def load_metrics(path: Path) -> dict[str, dict]:
    """situation -> {"columns", "conditions": {cond: {trial: {col: array over iterations}}}}."""
    data: dict[str, dict] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = [c for c in reader.fieldnames if c not in ("situation", "condition", "trial")]
        rows: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
        for r in reader:
            rows[r["situation"]][r["condition"]][int(r["trial"])].append([float(r[c]) for c in cols])
    for sit, conds in rows.items():
        data[sit] = {"columns": cols, "conditions": {}}
        for cond, trials in conds.items():
            data[sit]["conditions"][cond] = {
                t: dict(zip(cols, np.array(sorted(v, key=lambda x: x[0])).T)) for t, v in sorted(trials.items())
            }
    return data


def _scenario_for(situation: str, scenario: str | None = None):
    return load_scenario(scenario or (situation if situation in BUILTIN else situation))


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
                      scenario: str | None = None) -> dict:
    sc = _scenario_for(situation, scenario)
    order = [c for c in condition_order(sc) if c in sit_data["conditions"]]
    targets = list(sc.targets)
    trials = min(len(v) for v in sit_data["conditions"].values())
    stats = {"situation": situation, "trials": trials, "seed": seed, "effects": effects(sit_data, order, targets)}
    compared = []
    for pe in sc.paper_effects:
        ours = next(e for e in stats["effects"] if e["metric"] == pe.metric and e["target"] == pe.target)
        compared.append({"metric": pe.metric, "target": pe.target, "paper": {"t": pe.t, "df": pe.df, "p": pe.p},
                         "ours": {k: ours[k] for k in ("t", "df", "p")}, "agree": agrees(pe.t, ours)})
    stats["paper_comparison"] = compared
    predicted = []
    for pr in sc.model_predictions:
        ours = next(e for e in stats["effects"] if e["metric"] == pr.metric and e["target"] == pr.target)
        predicted.append({"metric": pr.metric, "target": pr.target, "sign": pr.sign, "why": pr.why,
                          "ours": {k: ours[k] for k in ("t", "df", "p")},
                          "as_predicted": bool(np.sign(ours["t"]) == pr.sign and ours["p"] < 0.05)})
    stats["model_predictions"] = predicted
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    figures(sit_data, situation, order, targets, out / "figures", sc.paths)
    (out / "report.md").write_text(report_section(stats, sc.description))
    return stats


def report_section(stats: dict, description: str = "") -> str:
    lines = [f"## {stats['situation']}: {description}", "",
             f"{stats['trials']} trials per condition, seed {stats['seed']}; conditions in order "
             f"{', '.join(stats['effects'][0]['conditions'])}; end state = mean over iterations "
             f"{END_WINDOW[0]}-{END_WINDOW[1]}; t of the linear trend (GLM).", ""]

    def ours_of(c: dict) -> tuple[str, str]:
        e = next(e for e in stats["effects"] if e["metric"] == c["metric"] and e["target"] == c["target"])
        return c["metric"] + (f" {c['target']}" if c["target"] else ""), \
            ", ".join(f"{k} {v:.4g}" for k, v in e["end_means"].items())

    if stats["paper_comparison"]:
        lines += ["| effect | paper t (df), p | ours t (df), p | end means (ours) | agree |",
                  "| --- | --- | --- | --- | --- |"]
        for c in stats["paper_comparison"]:
            name, means = ours_of(c)
            lines.append(f"| {name} | {c['paper']['t']:+.2f} ({c['paper']['df']}), {c['paper']['p']:.3g} | "
                         f"{c['ours']['t']:+.2f} ({c['ours']['df']}), {c['ours']['p']:.3g} | {means} | "
                         f"{'yes' if c['agree'] else '**no**'} |")
        n_ok = sum(c["agree"] for c in stats["paper_comparison"])
        lines += ["", f"{n_ok} of {len(stats['paper_comparison'])} reported effects agree.", ""]
    predicted = stats.get("model_predictions", [])
    if predicted:
        lines += ["Effects the model predicts (declared in the scenario file; **not from the paper**): the sign "
                  "of t, as predicted if p < 0.05.", "",
                  "| effect | predicted sign | ours t (df), p | end means (ours) | as predicted |",
                  "| --- | --- | --- | --- | --- |"]
        for c in predicted:
            name, means = ours_of(c)
            lines.append(f"| {name} | {'+' if c['sign'] > 0 else '-'} | {c['ours']['t']:+.2f} ({c['ours']['df']}), "
                         f"{c['ours']['p']:.3g} | {means} | {'yes' if c['as_predicted'] else '**no**'} |")
        n_ok = sum(c["as_predicted"] for c in predicted)
        lines += ["", f"{n_ok} of {len(predicted)} predicted effects came out as predicted.", ""]
    if not stats["paper_comparison"]:
        shown = {(c["metric"], c["target"]) for c in predicted}
        rest = [e for e in stats["effects"] if (e["metric"], e["target"]) not in shown]
        if rest:
            lines += ["Other end-state trends (no prediction declared):", "",
                      "| effect | ours t (df), p | end means (ours) |", "| --- | --- | --- |"]
            for e in rest:
                name, means = ours_of(e)
                lines.append(f"| {name} | {e['t']:+.2f} ({e['df']}), {e['p']:.3g} | {means} |")
            lines.append("")
    lines += [f"![panel b](figures/{stats['situation']}_paths.png)", "",
              f"![panel c](figures/{stats['situation']}_timecourses.png)", ""]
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
        for sit, sit_data in data.items():
            run = next((r for r in meta["runs"] if r["situation"] == sit), {})
            all_stats.append(analyse_situation(sit_data, sit, path.parent, run.get("seed"), run.get("scenario")))
    return all_stats
