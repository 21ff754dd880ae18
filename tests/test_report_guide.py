"""The combined report says, beside the agreement count, what the count does not: sizes, contrasts,
mechanisms, emotion reading, and which defaults were calibrated."""

from __future__ import annotations

from services.cli.science import reading_guide, write_combined_report


def _q(x: float) -> dict:
    return {"n": 5, "min": -x, "q05": x / 2, "median": x / 2, "q95": x, "max": x}


def _stats() -> list[dict]:
    def cmp(ratio):
        return {"metric": "fe", "target": None, "paper": {"t": 10.0}, "ours": {"t": 10.0 * ratio, "df": 8, "p": 1e-4},
                "agree": True, "ratio": ratio}

    def pair(a, b, agree):
        return {"pair": [a, b], "metric": "fe", "target": None, "agree": agree}

    def share(name, x):
        return {"mechanism": name, "description": name, "moving": {"share": x, "decisions": 10}}

    return [
        {"situation": "sitA", "params": {}, "paper_comparison": [cmp(0.3), cmp(1.0)],
         "pairwise": [pair("c1", "c2", True), pair("c2", "c3", False), pair("c2", "c3", None)],
         "mechanisms": [{"condition": "c2", "shares": [share("dp_minus_one", 0.1), share("pred_off", 0.5)],
                         "valence": {"agent1": _q(0.12)}, "certainty_mutual": {"agent2": _q(0.9), "cube1": _q(0.04)}}]},
        {"situation": "sitB", "params": {"turn_deg": 30.0}, "paper_comparison": [cmp(3.0)], "pairwise": []},
    ]


def test_guide_reports_sizes_contrasts_mechanisms_and_calibrated_defaults():
    text = "\n".join(reading_guide(_stats()))
    assert "median 1.00 (range 0.30-3.00); 1 of 3 lie within 0.5-2" in text
    assert "1 of 2 contrasts agree" in text and "sitA c2 -> c3 (0 of 1)" in text and "sitA c1 -> c2" not in text
    assert "1 of 2 probes change at least 20%" in text
    assert "| dp_minus_one | pred_off |" in text and "| sitA | c2 | 0.10 | **0.50** |" in text
    assert "largest valence any agent expressed is 0.12" in text and "at most 0.040" in text  # agents' rows left out
    assert "turn_deg = 40.0" in text and "imagined_step_scale = 2.0" in text and "{'turn_deg': 30.0}" in text
    assert "fov_h_deg = 90.0" in text.split("feasibility runs")[1] and "turn_deg = " not in text.split("feasibility runs")[1]


def test_combined_report_carries_the_guide(tmp_path):
    stats = _stats()
    for s in stats:
        (tmp_path / s["situation"]).mkdir()
        (tmp_path / s["situation"] / "report.md").write_text(f"## {s['situation']}\n")
    write_combined_report(tmp_path, stats, 12.0)
    report = (tmp_path / "report.md").read_text()
    assert report.index("3 of 3 effects") < report.index("Read with it:") < report.index("## sitA")
    assert "1 of 2 contrasts agree" in report
