"""docs/results/robustness/README.md's table is the one its runs' stats.json give."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_committed_table_is_written_from_the_committed_stats(tmp_path):
    spec = importlib.util.spec_from_file_location("robustness_index", ROOT / "scripts" / "robustness_index.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    copy = tmp_path / "robustness"
    shutil.copytree(ROOT / "docs" / "results" / "robustness", copy)
    readme = (copy / "README.md").read_text()
    cleared = readme.split(module.BEGIN)[0] + module.BEGIN + "\n" + module.END + readme.split(module.END)[1]
    (copy / "README.md").write_text(cleared)
    module.main(copy)
    assert (copy / "README.md").read_text() == readme
    assert readme.count("| [seed") == sum(1 for p in copy.iterdir() if (p / "stats.json").exists()) == 15
