"""`pcm reproduce` end to end on a few trials: the four situations' sections, the combined stats, and the
'Read with it' list in the report and on the terminal, its figures those of the stats written."""

from __future__ import annotations

import json
import statistics
import subprocess
from pathlib import Path

from pcm_lib.params import ModelParams
from services.cli import main


def test_reproduce_writes_the_four_sections_and_what_the_count_does_not_say(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--trials", "2", "--jobs", "1", "--mechanism-trials", "1", "--seed", "3",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    report = (out / "report.md").read_text()
    stats = json.loads((out / "stats.json").read_text())
    assert [s["situation"] for s in stats] == ["situation1", "situation2", "situation3", "situation4"]
    heads = [report.index(f"## {s['situation']}") for s in stats]
    assert report.index("Read with it:") < heads[0] and heads == sorted(heads)
    ratios = [c["ratio"] for s in stats for c in s["paper_comparison"]]
    assert len(ratios) == 17
    assert f"median {statistics.median(ratios):.2f}" in report
    assert f"{sum(0.5 <= r <= 2 for r in ratios)} of 17 lie within 0.5-2" in report
    assert "Mechanisms (1 probed trial per condition)" in report
    assert "# Read with it:" in printed and f"# - Sizes: ours / paper |t| has median {statistics.median(ratios):.2f}" in printed
    assert all((out / s["situation"] / "figures").is_dir() for s in stats)
    # what made it: every ModelParams field as run, and the checkout's commit
    assert all(s["model_params"] == ModelParams().model_dump() for s in stats)
    root = Path(__file__).resolve().parents[1]
    if (root / ".git").exists():
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=root).stdout.strip()
        assert {s["versions"]["pcm_commit"] for s in stats} == {head}
        assert f"at commit {head[:12]}" in report
