"""Parameter sweeps on Dask: a design over ModelParams fields, each point a full experiment.

``pcm sweep SPEC.toml --out DIR`` reads a spec (see docs/sweeps.md), checks it
whole before any work, draws its design (a grid, or SALib's Morris or Sobol
sample) and runs, for every point, each named situation for N trials with the
same seeds as ``pcm experiment --seed S`` (so points compare trial by trial).
A task is one (point, situation): ``run_task`` runs the experiment exactly as
``pcm experiment`` does and returns its stats and metrics; it is pure (the
same task always gives the same result), so Dask may rerun it elsewhere when a
worker dies.  The client writes each result atomically as it arrives, under
``DIR/points/<point>/``; a rerun with the same ``--out`` submits only the
tasks whose result is missing.  At the end ``points.parquet`` (and
``points.csv``) hold the tidy table: one row per point x situation x effect.

``pcm sweep --analyse DIR`` writes the sensitivity of each effect to each
parameter (SALib's indices for their designs, main effects for a grid) and,
for each pair of swept parameters, a heat map of how many of the paper's
effects hold.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import itertools
import json
import logging
import math
import os
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pcm_lib.params import ModelParams
from pcm_lib.scenario import BUILTIN, ScenarioDef, ScenarioError, build
from pcm_lib.stats import END_WINDOW

from ..runtime.deployment import load_simulated
from ..runtime.toml_file import read_toml
from .provenance import versions

DESIGNS = ("grid", "morris", "sobol")
_PYPLOT = threading.Lock()
SPEC_KEYS = {"name", "description", "situations", "trials", "seed", "fixed", *DESIGNS}


class SpecError(ValueError):
    """A sweep spec that cannot run; the message names the field."""


# --- the spec -------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep spec: what to run, over which parameters, by which design."""

    name: str
    situations: tuple[str, ...]  # built-in names, or scenario files (absolute paths)
    trials: int
    seed: int
    design: str  # grid | morris | sobol
    params: dict  # grid: name -> list of values; morris / sobol: name -> [low, high]
    options: dict = field(default_factory=dict)  # morris: trajectories, levels; sobol: samples
    fixed: dict = field(default_factory=dict)  # ModelParams overrides of every point
    description: str = ""

    def as_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "situations": list(self.situations),
                "trials": self.trials, "seed": self.seed, "design": self.design, "params": self.params,
                "options": self.options, "fixed": self.fixed}

    @property
    def names(self) -> list[str]:
        return list(self.params)


def _field_error(name: str, value, problem: str) -> SpecError:
    return SpecError(f"{name} = {value!r}: {problem}")


def _check_value(name: str, value, where: str) -> None:
    """One ModelParams value, checked by ModelParams itself (type and range)."""
    from pydantic import ValidationError

    try:
        ModelParams(**{name: value})
    except ValidationError as exc:
        msg = exc.errors()[0]["msg"]
        raise _field_error(f"{where}.{name}", value, msg) from None


def _check_name(name: str, where: str) -> None:
    if name not in ModelParams.model_fields:
        raise SpecError(f"{where}.{name}: unknown parameter; ModelParams fields are "
                        f"{', '.join(ModelParams.model_fields)}")


def parse_spec(data: dict, base: Path = Path(".")) -> SweepSpec:
    """Check a spec (the TOML's tables) entirely; raise SpecError naming the first bad field."""
    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise SpecError(f"{sorted(unknown)[0]}: unknown spec field; fields are {', '.join(sorted(SPEC_KEYS))}")
    designs = [d for d in DESIGNS if d in data]
    if len(designs) != 1:
        raise SpecError(f"design: give exactly one of [grid], [morris], [sobol] (found {designs or 'none'})")
    design = designs[0]
    scenarios = _parse_situations(data.get("situations"), base)
    trials, seed = data.get("trials", 100), data.get("seed", 0)
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 2:
        raise _field_error("trials", trials, "an integer >= 2 (the statistics need two trials per condition)")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _field_error("seed", seed, "a non-negative integer")
    fixed = data.get("fixed", {})
    if not isinstance(fixed, dict):
        raise SpecError("fixed: a table of ModelParams values")
    for k, v in fixed.items():
        _check_name(k, "fixed")
        _check_value(k, v, "fixed")
    table = data[design]
    if not isinstance(table, dict):
        raise SpecError(f"{design}: a table")
    if design == "grid":
        params, options = _parse_grid(table, fixed), {}
    else:
        params = _parse_bounds(design, table, fixed)
        options = _parse_sampler_options(design, table, params)
    spec = SweepSpec(str(data.get("name", "sweep")), tuple(ref for ref, _ in scenarios), trials, seed, design, params, options,
                     dict(fixed), str(data.get("description", "")))
    _check_in_situations(spec, [sc for _, sc in scenarios])
    return spec


def _parse_situations(sits, base: Path) -> list[tuple[str, ScenarioDef]]:
    """Each situation's reference and its scenario, loaded once: built-in names as they are, scenario
    files resolved against the spec's folder."""
    if not isinstance(sits, list) or not sits or not all(isinstance(s, str) for s in sits):
        raise SpecError("situations: a non-empty list of built-in names or scenario files")
    scenarios = []
    for s in sits:
        ref = s if s in BUILTIN else str((base / s).resolve())
        try:
            scenarios.append((ref, load_simulated(ref)))
        except ScenarioError as exc:
            raise SpecError(f"situations: {exc}") from None
    return scenarios


def _parse_grid(params: dict, fixed: dict) -> dict:
    """[grid]: each parameter a non-empty list of distinct values ModelParams accepts."""
    if not params:
        raise SpecError("grid: empty (give at least one parameter and its values)")
    for k, values in params.items():
        _check_name(k, "grid")
        if k in fixed:
            raise SpecError(f"grid.{k}: also in [fixed]")
        if not isinstance(values, list) or not values:
            raise _field_error(f"grid.{k}", values, "an empty grid: give a non-empty list of values")
        if len(set(map(repr, values))) != len(values):
            raise _field_error(f"grid.{k}", values, "values repeat")
        for v in values:
            _check_value(k, v, "grid")
    return params


def _parse_bounds(design: str, table: dict, fixed: dict) -> dict:
    """[morris] / [sobol]: the bounds table, each real-valued parameter's [low, high] as floats."""
    bounds = table.get("bounds", {})
    allowed = {"bounds", "trajectories", "levels"} if design == "morris" else {"bounds", "samples"}
    extra = set(table) - allowed
    if extra:
        raise SpecError(f"{design}.{sorted(extra)[0]}: unknown field; fields are {', '.join(sorted(allowed))}")
    if not isinstance(bounds, dict) or not bounds:
        raise SpecError(f"{design}.bounds: empty (give each parameter's [low, high])")
    params = {}
    for k, b in bounds.items():
        _check_name(k, f"{design}.bounds")
        if k in fixed:
            raise SpecError(f"{design}.bounds.{k}: also in [fixed]")
        if ModelParams.model_fields[k].annotation is not float:
            raise SpecError(f"{design}.bounds.{k}: only real-valued parameters have bounds (use a grid)")
        if (not isinstance(b, list) or len(b) != 2 or not all(isinstance(x, (int, float)) for x in b)
                or not b[0] < b[1]):
            raise _field_error(f"{design}.bounds.{k}", b, "[low, high] with low < high")
        for v in b:
            _check_value(k, float(v), f"{design}.bounds")
        params[k] = [float(b[0]), float(b[1])]
    return params


def _parse_sampler_options(design: str, table: dict, params: dict) -> dict:
    """Morris's trajectories and levels, or Sobol's sample count (a power of two, two parameters at least)."""
    if design == "morris":
        options = {"trajectories": table.get("trajectories", 10), "levels": table.get("levels", 4)}
        for k, lo in (("trajectories", 2), ("levels", 2)):
            v = options[k]
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise _field_error(f"morris.{k}", v, f"an integer >= {lo}")
        return options
    n = table.get("samples", 8)
    if not isinstance(n, int) or isinstance(n, bool) or n < 2 or n & (n - 1):
        raise _field_error("sobol.samples", n, "a power of two >= 2 (Sobol' sequences)")
    if len(params) < 2:
        raise SpecError("sobol.bounds: give at least two parameters")
    return {"samples": n}


def _check_in_situations(spec: SweepSpec, scenarios: list[ScenarioDef]) -> None:
    """Every extreme value against every situation's scenario and condition (their own parameters included)."""
    extremes = {k: ([v[0], v[-1]] if spec.design == "grid" else v) for k, v in spec.params.items()}
    for sc in scenarios:
        for cond in sc.conditions:
            for k, values in extremes.items():
                for v in values:
                    try:
                        build(sc, cond, {**spec.fixed, k: v})
                    except (ScenarioError, ValueError) as exc:
                        raise SpecError(f"{spec.design}.{k} = {v!r} in {sc.name}/{cond}: {exc}") from None


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    return parse_spec(read_toml(path, SpecError), path.parent)


def design_points(spec: SweepSpec) -> list[dict]:
    """The design: one dict of parameter values per point, in a fixed order (seeded)."""
    names = spec.names
    if spec.design == "grid":
        return [dict(zip(names, combo)) for combo in itertools.product(*(spec.params[n] for n in names))]
    problem = salib_problem(spec)
    if spec.design == "morris":
        from SALib.sample import morris

        x = morris.sample(problem, spec.options["trajectories"], num_levels=spec.options["levels"], seed=spec.seed)
    else:
        from SALib.sample import sobol

        x = sobol.sample(problem, spec.options["samples"], calc_second_order=False, seed=spec.seed)
    return [{n: float(v) for n, v in zip(names, row)} for row in x]


def salib_problem(spec: SweepSpec) -> dict:
    return {"num_vars": len(spec.names), "names": spec.names, "bounds": [spec.params[n] for n in spec.names]}


def point_id(index: int) -> str:
    return f"p{index:04d}"


# --- one task: a point's experiment in one situation -------------------------------------

def run_task(task: dict) -> dict:
    """Run one point's experiment in one situation, as ``pcm experiment`` would; return its results.

    Pure: the result depends only on ``task`` (scenario, trials, seed, params),
    so a rerun on another worker gives the same result.  Works on the
    worker's own disk (a temporary folder) and returns everything: the stats
    (``analysis.rebuild``: what stats.json holds), each effect's d, and
    metrics.csv (gzip).
    """
    from .analysis import load_metrics, rebuild
    from .experiment import run_experiment

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pcm-sweep-") as tmp:
        out = Path(tmp) / "experiment"
        run_experiment(task["scenario"], out, task["trials"], task["seed"], jobs=1, quiet=True,
                       params=tuple(task["params"].items()))
        with _PYPLOT:  # the figures go through pyplot's global state: one task at a time per process
            stats = rebuild(out)[0]
        raw = (out / "metrics.csv").read_bytes()
        d = effect_sizes(load_metrics(out / "metrics.csv")[stats["situation"]], stats)
    return {"point": task["point"], "situation": stats["situation"], "scenario": task["scenario"],
            "params": task["params"], "stats": stats, "d": d, "metrics_csv_gz": gzip.compress(raw, mtime=0),
            "seconds": round(time.perf_counter() - started, 2), "host": socket.gethostname()}


def effect_sizes(sit_data: dict, stats: dict) -> dict[str, float]:
    """Cohen's d of each effect: last minus first condition of the trend's order, end states, pooled SD.

    End state as ``analysis.effects`` takes it (mean over iterations
    END_WINDOW); pooled SD with n - 1 in each group.
    """
    out = {}
    for e in stats["effects"]:
        col = e["metric"] if e["target"] is None else f"{e['metric']}_{e['target']}"
        first, last = e["conditions"][0], e["conditions"][-1]
        groups = []
        for c in (first, last):
            vals = []
            for tr in sit_data["conditions"].get(c, {}).values():
                it = tr["iteration"]
                mask = (it >= END_WINDOW[0]) & (it <= END_WINDOW[1])
                vals.append(float(np.mean(tr[col][mask])))
            groups.append(np.array(vals))
        a, b = groups
        if len(a) < 2 or len(b) < 2:
            out[effect_name(e)] = float("nan")
            continue
        pooled = math.sqrt(((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / (len(a) + len(b) - 2))
        out[effect_name(e)] = float((b.mean() - a.mean()) / pooled) if pooled > 0 else float("nan")
    return out


def effect_name(e: dict) -> str:
    return e["metric"] + (f"_{e['target']}" if e.get("target") else "")


# --- the sweep's folder -------------------------------------------------------------------

def write_atomic(path: Path, data: bytes) -> None:
    """Write the whole file or nothing: a temporary file in the same folder, fsync, rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)  # mkstemp's 0600 is for the temporary name only
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def situation_key(ref: str) -> str:
    """A file-name-safe key for a situation reference (a built-in name, or a file's stem and hash)."""
    if ref in BUILTIN:
        return ref
    return f"{Path(ref).stem}-{hashlib.sha1(ref.encode()).hexdigest()[:8]}"


def result_path(out: Path, point: str, situation_ref: str) -> Path:
    return out / "points" / point / f"{situation_key(situation_ref)}.json"


def _sweep_record(spec: SweepSpec, points: list[dict]) -> dict:
    from .experiment import trial_seed

    return {"spec": spec.as_dict(), "points": [{"point": point_id(i), "params": p} for i, p in enumerate(points)],
            "seeds": {"seed": spec.seed, "trial_seeds": [trial_seed(spec.seed, i) for i in range(spec.trials)]},
            "defaults": ModelParams().model_dump(), "versions": versions()}


def _check_resumable(out: Path, record: dict) -> None:
    """A folder with a sweep in it takes only the same sweep (same spec, design and model defaults)."""
    old = json.loads((out / "sweep.json").read_text())
    if old["spec"] != record["spec"]:
        diff = sorted(k for k in set(old["spec"]) | set(record["spec"]) if old["spec"].get(k) != record["spec"].get(k))
        raise SpecError(f"{out} holds another sweep (spec differs in: {', '.join(diff)}); use another --out")
    if old["points"] != record["points"]:
        raise SpecError(f"{out}: the design drawn now differs from the one recorded (another SALib?); "
                        "use another --out")
    changed = sorted(k for k in record["defaults"] if old["defaults"].get(k) != record["defaults"][k])
    if changed:
        raise SpecError(f"{out}: the model's defaults changed since this sweep started ({', '.join(changed)}); "
                        "its points would not compare: use another --out")


# --- running -------------------------------------------------------------------------------

def _tasks(spec: SweepSpec, points: list[dict]) -> list[dict]:
    return [{"point": point_id(i), "scenario": ref, "trials": spec.trials, "seed": spec.seed,
             "params": {**spec.fixed, **p}}
            for i, p in enumerate(points) for ref in spec.situations]


def _store(out: Path, result: dict) -> None:
    """A task's result: metrics first, then the json whose presence marks the task done."""
    base = result_path(out, result["point"], result["scenario"])
    write_atomic(base.with_suffix(".metrics.csv.gz"), result["metrics_csv_gz"])
    meta = {k: v for k, v in result.items() if k != "metrics_csv_gz"}
    write_atomic(base, json.dumps(meta, indent=1).encode())


def run_sweep(spec_path: str | Path, out: str | Path, scheduler: str | None = None, workers: int | None = None,
              quiet: bool = False, processes: bool = True) -> dict:
    """Run (or resume) a sweep; return {"tasks", "skipped", "ran"} (and "failed": the tasks that raised).

    See the module docstring.  A failed task leaves no result: a rerun retries it.
    """
    from distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    spec = load_spec(spec_path)
    out = Path(out)
    points = design_points(spec)
    record = _sweep_record(spec, points)
    if (out / "sweep.json").exists():
        _check_resumable(out, record)
        record["versions"] = json.loads((out / "sweep.json").read_text())["versions"] | {"resumed_with": versions()}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "sweep.json", json.dumps(record, indent=1).encode())
    tasks = _tasks(spec, points)
    todo = [t for t in tasks if not result_path(out, t["point"], t["scenario"]).exists()]
    summary = {"tasks": len(tasks), "skipped": len(tasks) - len(todo), "ran": 0}
    if todo:
        cluster = None
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=processes, host="127.0.0.1", dashboard_address=None,
                                   silence_logs=logging.ERROR)
        try:
            with Client(scheduler or cluster) as client:
                futures = [client.submit(run_task, t, key=f"pcm-sweep-{spec.name}-{t['point']}-"
                                                           f"{situation_key(t['scenario'])}-{_digest(t)}", pure=True)
                           for t in todo]
                mine = {f.key for f in futures}
                bar = tqdm(total=len(tasks), initial=summary["skipped"], desc=spec.name, unit="task",
                           disable=quiet or None, dynamic_ncols=True)  # None: no bar off a terminal
                try:
                    for fut in as_completed(futures):
                        try:
                            _store(out, fut.result())
                            summary["ran"] += 1
                        except Exception as exc:  # the task's own error, after Dask's retries: keep going
                            summary.setdefault("failed", []).append(f"{fut.key}: {type(exc).__name__}: {exc}")
                        fut.release()
                        running = min(sum(client.nthreads().values()),
                                      sum(1 for keys in client.processing().values() for k in keys if k in mine))
                        bar.set_postfix(done=summary["skipped"] + summary["ran"], running=running,
                                        left=len(tasks) - summary["skipped"] - summary["ran"])
                        bar.update()
                finally:
                    bar.close()
        finally:
            if cluster is not None:
                cluster.close()
    table = collect(out)
    write_table(out, table)
    return summary


def _digest(task: dict) -> str:
    return hashlib.sha1(json.dumps(task, sort_keys=True).encode()).hexdigest()[:12]


# --- the tidy table ------------------------------------------------------------------------

def _flatten(prefix: str, value, into: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}" if prefix else str(k), v, into)
    elif isinstance(value, (list, tuple)):
        if all(not isinstance(v, (dict, list, tuple)) for v in value):
            into[prefix] = json.dumps(value)
    else:
        into[prefix] = value


def table_rows(result: dict, params: dict, names: list[str]) -> list[dict]:
    """The tidy rows of one task's result: every effect, then any other list of measures stats.json holds.

    Effects carry the paper's t, df, p where the paper reports them, and
    ours/paper ratios of t and of log10 p.  Lists of records in stats.json
    other than ``effects`` and ``paper_comparison`` (for example mechanism
    measures) become rows of their own kind, their fields flattened into columns.
    """
    stats = result["stats"]
    base = {"point": result["point"], **{n: params.get(n) for n in names}, "situation": stats["situation"],
            "trials": stats.get("trials"), "seed": stats.get("seed")}
    paper = {effect_name(c): c for c in stats.get("paper_comparison", [])}
    rows = []
    for e in stats["effects"]:
        name = effect_name(e)
        row = {**base, "kind": "effect", "effect": name, "metric": e["metric"], "target": e.get("target"),
               "t": e["t"], "df": e["df"], "p": e["p"], "d": result["d"].get(name)}
        for c, v in (e.get("end_means") or {}).items():
            row[f"end_mean_{c}"] = v
        c = paper.get(name)
        if c is not None:
            pt, pp = c["paper"]["t"], c["paper"]["p"]
            row.update(paper_t=pt, paper_df=c["paper"]["df"], paper_p=pp, t_ratio=e["t"] / pt if pt else None,
                       log10p_ratio=(math.log10(e["p"]) / math.log10(pp)) if 0 < e["p"] and 0 < pp < 1 else None,
                       holds=bool(c["agree"]), paper_effect=True)
        else:
            row.update(paper_effect=False)
        for k, v in e.items():  # whatever else an effect carries
            if k not in ("metric", "target", "conditions", "t", "df", "p", "end_means"):
                _flatten(k, v, row)
        rows.append(row)
    for key, value in stats.items():
        if key in ("effects", "paper_comparison") or not isinstance(value, list):
            continue
        for i, rec in enumerate(value):
            if not isinstance(rec, dict):
                continue
            row = {**base, "kind": key}
            name = next((str(rec[k]) for k in ("name", "measure", "metric", "contrast") if k in rec), str(i))
            if rec.get("target"):
                name += f"_{rec['target']}"
            row["effect"] = name
            _flatten("", rec, row)
            rows.append(row)
    return rows


def collect(out: Path):
    """The tidy table of every result present (a pandas DataFrame)."""
    import pandas as pd

    record = json.loads((Path(out) / "sweep.json").read_text())
    names = list(record["spec"]["params"])
    rows = []
    for p in record["points"]:
        for ref in record["spec"]["situations"]:
            path = result_path(Path(out), p["point"], ref)
            if path.exists():
                rows.extend(table_rows(json.loads(path.read_text()), p["params"], names))
    return pd.DataFrame(rows)


def write_table(out: Path, table) -> None:
    buf = io.BytesIO()
    table.to_parquet(buf, index=False)
    write_atomic(Path(out) / "points.parquet", buf.getvalue())
    write_atomic(Path(out) / "points.csv", table.to_csv(index=False).encode())


def point_metrics(out: Path, point: str, situation_ref: str) -> bytes:
    """metrics.csv of one point's experiment in one situation, as ``pcm experiment`` writes it."""
    return gzip.decompress(result_path(Path(out), point, situation_ref).with_suffix(".metrics.csv.gz").read_bytes())


# --- analysis ------------------------------------------------------------------------------

def analyse(out: str | Path) -> dict:
    """Sensitivity of each effect's t to each parameter, and heat maps of the effects that hold.

    Writes ``sensitivity.csv`` (effect, parameter, index, value), ``sensitivity.md``
    (per effect, the parameters by influence) and ``figures/heatmap_<a>__<b>.png|pdf``.
    Morris designs: SALib's mu*, mu and sigma of the elementary effects;
    Sobol: S1 and ST; grids: main effects (the mean t at each value of a
    parameter over all other points; the index is their range) -- a
    one-at-a-time table.  Heat maps: for each pair of swept parameters, the
    mean number of the paper's effects that hold (sign and p, as the report
    counts them) in each cell, over the points there; Morris and Sobol values
    are binned into quantiles.
    """
    import pandas as pd

    out = Path(out)
    record = json.loads((out / "sweep.json").read_text())
    spec = record["spec"]
    names = list(spec["params"])
    path = out / "points.parquet"
    table = pd.read_parquet(path) if path.exists() else collect(out)
    if table.empty:
        raise SpecError(f"{out}: no results yet (run the sweep first)")
    effects = table[(table["kind"] == "effect") & table["paper_effect"]].copy()
    effects["effect_id"] = effects["situation"] + ":" + effects["effect"]
    points = [p["point"] for p in record["points"]]
    complete = _complete_points(table, points, len(spec["situations"]))
    rows = []
    for eid, grp in effects.groupby("effect_id", sort=False):
        y_by_point = grp.set_index("point")["t"]
        rows += _sensitivity(spec, record, eid, y_by_point, complete)
    sens = pd.DataFrame(rows, columns=["effect", "parameter", "index", "value"])
    write_atomic(out / "sensitivity.csv", sens.to_csv(index=False).encode())
    write_atomic(out / "sensitivity.md", _sensitivity_md(spec, sens, effects, complete).encode())
    held = (effects[effects["point"].isin(complete)].groupby("point")["holds"].sum()
            .reindex(complete).astype(float))
    figs = _heatmaps(out, spec, record, held) if len(names) >= 2 else []
    return {"effects": int(effects["effect_id"].nunique()), "complete_points": len(complete),
            "points": len(points), "figures": [str(f) for f in figs]}


def _complete_points(table, points: list[str], n_situations: int) -> list[str]:
    have = table.groupby("point")["situation"].nunique()
    return [p for p in points if have.get(p, 0) == n_situations]


def _sensitivity(spec: dict, record: dict, eid: str, y_by_point, complete: list[str]) -> list[tuple]:
    names = list(spec["params"])
    values = {p["point"]: p["params"] for p in record["points"]}
    design = spec["design"]
    out = []
    if design == "grid" or len(complete) < len(record["points"]):
        # main effects (a one-at-a-time table); also for SALib designs not yet complete
        pts = [p for p in complete if p in y_by_point.index]
        for n in names:
            means = {}
            for p in pts:
                means.setdefault(values[p][n], []).append(float(y_by_point[p]))
            m = {v: float(np.mean(ys)) for v, ys in means.items()}
            for v, mv in m.items():
                out.append((eid, n, f"mean_t_at_{v!r}", mv))
            out.append((eid, n, "main_effect_range", (max(m.values()) - min(m.values())) if m else float("nan")))
        return out
    problem = {"num_vars": len(names), "names": names, "bounds": [spec["params"][n] for n in names]}
    order = [p["point"] for p in record["points"]]
    y = np.array([float(y_by_point.get(p, np.nan)) for p in order])
    if not np.isfinite(y).all():
        return [(eid, n, "undefined", float("nan")) for n in names]
    if design == "morris":
        from SALib.analyze import morris

        x = np.array([[values[p][n] for n in names] for p in order])
        res = morris.analyze(problem, x, y, num_levels=spec["options"]["levels"], seed=spec["seed"])
        for i, n in enumerate(names):
            out += [(eid, n, "mu_star", float(res["mu_star"][i])), (eid, n, "mu", float(res["mu"][i])),
                    (eid, n, "sigma", float(res["sigma"][i]))]
    else:
        from SALib.analyze import sobol

        res = sobol.analyze(problem, y, calc_second_order=False, seed=spec["seed"])
        for i, n in enumerate(names):
            out += [(eid, n, "S1", float(res["S1"][i])), (eid, n, "ST", float(res["ST"][i]))]
    return out


def _sensitivity_md(spec: dict, sens, effects, complete: list[str]) -> str:
    key = {"grid": "main_effect_range", "morris": "mu_star", "sobol": "ST"}[spec["design"]]
    if key not in set(sens["index"]):
        key = "main_effect_range"
    lines = [f"# Sensitivity of sweep {spec['name']!r}", "",
             f"Design {spec['design']} over {', '.join(spec['params'])}; {len(complete)} complete points; "
             f"{spec['trials']} trials, seed {spec['seed']}.  Index: `{key}` of each effect's t "
             "(largest first).", "", "| effect | holds at | parameters by influence |", "| --- | --- | --- |"]
    for eid, grp in sens[sens["index"] == key].groupby("effect", sort=False):
        ranked = grp.sort_values("value", ascending=False, key=lambda s: s.abs())
        held = effects[(effects["effect_id"] == eid) & effects["point"].isin(complete)]["holds"]
        lines.append(f"| {eid} | {int(held.sum())}/{len(held)} points | "
                     + ", ".join(f"{r.parameter} ({r.value:.3g})" for r in ranked.itertuples()) + " |")
    return "\n".join(lines) + "\n"


def _levels(spec: dict, values: list) -> tuple[list, list]:
    """Cell labels and each point's cell index for one parameter's values."""
    if spec["design"] == "grid":
        levels = sorted(set(values))
        return [f"{v:g}" if isinstance(v, float) else str(v) for v in levels], [levels.index(v) for v in values]
    qs = np.quantile(values, np.linspace(0, 1, 5))
    cell = np.clip(np.searchsorted(qs, values, side="right") - 1, 0, 3)
    return [f"{qs[i]:.3g}-{qs[i + 1]:.3g}" for i in range(4)], list(cell)


def _heatmaps(out: Path, spec: dict, record: dict, held) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(spec["params"])
    values = {p["point"]: p["params"] for p in record["points"]}
    pts = list(held.index)
    n_effects = None
    figs = []
    (out / "figures").mkdir(exist_ok=True)
    for a, b in itertools.combinations(names, 2):
        la, ia = _levels(spec, [values[p][a] for p in pts])
        lb, ib = _levels(spec, [values[p][b] for p in pts])
        total = np.zeros((len(lb), len(la)))
        count = np.zeros_like(total)
        for p, i, j in zip(pts, ia, ib):
            total[j, i] += held[p]
            count[j, i] += 1
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        n_effects = n_effects or _paper_effect_count(spec)
        fig, ax = plt.subplots(figsize=(2.2 + 0.9 * len(la), 1.6 + 0.6 * len(lb)))
        im = ax.imshow(mean, origin="lower", cmap="viridis", aspect="auto", vmin=0, vmax=n_effects)
        for j in range(len(lb)):
            for i in range(len(la)):
                if count[j, i]:
                    ax.text(i, j, f"{mean[j, i]:.3g}", ha="center", va="center", color="w", fontsize=8)
        ax.set_xticks(range(len(la)), la, rotation=30 if spec["design"] != "grid" else 0)
        ax.set_yticks(range(len(lb)), lb)
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.set_title(f"paper effects that hold (of {n_effects})", fontsize=9)
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        for ext in ("png", "pdf"):
            path = out / "figures" / f"heatmap_{a}__{b}.{ext}"
            fig.savefig(path, dpi=150)
            figs.append(path)
        plt.close(fig)
    return figs


def _paper_effect_count(spec: dict) -> int:
    return sum(len(load_simulated(ref).paper_effects) for ref in spec["situations"])


# --- the command -----------------------------------------------------------------------------

def main(args) -> int:
    """``pcm sweep SPEC --out DIR [--scheduler ADDR] [--workers N]`` or ``pcm sweep --analyse DIR``."""
    try:
        if args.analyse:
            res = analyse(args.analyse)
            print(f"# {res['effects']} effects over {res['complete_points']} of {res['points']} points; "
                  f"sensitivity.csv, sensitivity.md and {len(res['figures'])} figure files in {args.analyse}")
            return 0
        if not args.spec or not args.out:
            print("error: pcm sweep SPEC.toml --out DIR (or pcm sweep --analyse DIR)", file=sys.stderr)
            return 2
        if args.workers is not None and args.workers < 1:
            print(f"error: --workers {args.workers}: give at least one worker", file=sys.stderr)
            return 2
        started = time.perf_counter()
        res = run_sweep(args.spec, args.out, args.scheduler, args.workers)
        print(f"# {res['ran']} tasks run, {res['skipped']} already done, of {res['tasks']}; "
              f"{time.perf_counter() - started:.1f} s; points.parquet and sweep.json in {args.out}")
        for line in res.get("failed", []):
            print(f"error: task {line}", file=sys.stderr)
        return 1 if res.get("failed") else 0
    except (SpecError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the scheduler cannot be reached (distributed raises OSError after its timeout)
        print(f"error: --scheduler {args.scheduler}: {exc}", file=sys.stderr)
        return 2
