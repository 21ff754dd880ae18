"""The combined report says, beside the agreement count, what the count does not: sizes, contrasts,
mechanisms, emotion reading, and which defaults were calibrated."""

from __future__ import annotations

from services.cli.science import write_combined_report
from services.science.guide import reading_guide


def _q(x: float) -> dict:
    return {"n": 5, "min": -x, "q05": x / 4, "median": x / 2, "q95": x * 0.8, "max": x}


def _stats(params_b: dict | None = None) -> list[dict]:
    def cmp(ratio):
        return {"metric": "fe", "target": None, "paper": {"t": 10.0}, "ours": {"t": 10.0 * ratio, "df": 8, "p": 1e-4},
                "agree": True, "ratio": ratio}

    def pair(a, b, agree, metric="fe"):
        return {"pair": [a, b], "metric": metric, "target": None, "agree": agree}

    def share(name, x, n=100):
        return {"mechanism": name, "description": name, "moving": {"share": x, "decisions": n}}

    return [
        {"situation": "sitA", "params": {}, "paper_comparison": [cmp(0.3), cmp(1.0)],
         "pairwise": [pair("c1", "c2", True), pair("c2", "c3", False), pair("c2", "c3", True, "valence"),
                      pair("c2", "c3", None, "aa_look")],
         "mechanisms": [{"condition": "c2", "trials": 30,
                         "shares": [share("dp_minus_one", 0.1, 8), share("pred_off", 0.5), share("scb_off", None, 0)],
                         "valence": {"agent1": _q(0.12), "agent2": _q(0.1)}, "certainty_mutual": {"agent2": _q(0.9), "cube1": _q(0.05)}}]},
        {"situation": "sitB", "params": params_b or {}, "paper_comparison": [cmp(3.0)], "pairwise": []},
    ]


def test_guide_reports_sizes_contrasts_mechanisms_and_calibrated_defaults():
    text = "\n".join(reading_guide(_stats({"turn_deg": 30.0})))
    assert "median 1.00 (range 0.30-3.00); 1 of 3 lie within 0.5-2" in text
    assert "2 of 3 contrasts agree" in text and "sitA c2 -> c3 (1 of 2)" in text and "sitA c1 -> c2" not in text
    assert "Mechanisms (30 probed trials per condition): 1 of 2 probes change at least 20%" in text
    assert "| dp_minus_one | pred_off |" in text and "scb_off" not in text  # a probe without decisions is left out
    assert "| sitA | c2 | 0.10 (8) | **0.50** |" in text  # a thin cell shows its decisions
    assert "largest valence any agent expressed is 0.12" in text
    assert "at most 0.040" in text  # the 95th percentile of the objects' certainty, not the agents' nor the max
    calibrated, feasibility = text.split("feasibility runs")
    assert "turn_deg = 40.0" in calibrated and "imagined_step_scale" not in calibrated  # the text's value, not a calibration
    assert "fov_h_deg = 90.0" in feasibility and "unit_m = 0.044" in feasibility and "turn_deg = " not in feasibility
    assert "overrides {'sitA': {}, 'sitB': {'turn_deg': 30.0}}" in text  # different per situation: named per situation


def test_guide_names_one_override_once():
    stats = _stats({"turn_deg": 30.0})
    stats[0]["params"] = {"turn_deg": 30.0}
    assert "this run overrides {'turn_deg': 30.0}." in "\n".join(reading_guide(stats))
    assert "overrides" not in "\n".join(reading_guide(_stats()))


def test_combined_report_carries_the_guide(tmp_path):
    stats = _stats()
    for s in stats:
        (tmp_path / s["situation"]).mkdir()
        (tmp_path / s["situation"] / "report.md").write_text(f"## {s['situation']}\n")
    write_combined_report(tmp_path, stats, 12.0)
    report = (tmp_path / "report.md").read_text()
    assert report.index("3 of 3 effects") < report.index("Read with it:") < report.index("## sitA")
    assert "2 of 3 contrasts agree" in report


def test_guide_says_what_made_the_run_and_whether_its_seed_chose_the_defaults():
    stats = _stats()
    for s in stats:
        s["seed"] = 0
    stats[0]["versions"] = {"pcm": "0.1.0", "pcm_commit": "0123456789abcdef" * 2 + "01234567", "pcm_dirty": True}
    first = reading_guide(stats)[2]
    assert first.startswith("- Made by pcm 0.1.0 at commit 0123456789ab with local changes to tracked files.")
    assert "Seed 0: one of the seeds the calibrated defaults were chosen on (0, 1, 2" in first
    assert "in-sample" in first and "docs/results/robustness/" in first
    for s in stats:
        s["seed"] = 9601
    stats[0]["versions"]["pcm_dirty"] = False
    first = reading_guide(stats)[2]
    assert "local changes" not in first and "Seed 9601: not one of the seeds" in first and "in-sample" not in first
    del stats[0]["versions"]
    assert reading_guide(stats)[2].startswith("- Made by code whose commit the run did not record.")


def test_guide_says_where_contrasts_repeat_the_effects_tests():
    stats = _stats()
    two = {"pair": ["x", "y"], "metric": "fe", "target": None, "agree": True}
    stats[1]["pairwise"] = [two, {**two, "metric": "valence"}]
    text = "\n".join(reading_guide(stats))
    assert "in sitB (two conditions) the contrasts are the reported effects' own tests" in text
    assert "in sitA" not in text
