"""What produced a result: the code's commit, whether its tracked files differed from it, and the
versions of the libraries that decide its numbers (written into sweep.json, experiment.json and
stats.json so a reader can tell two results apart without asking)."""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

LIBRARIES = ("pcm", "numpy", "scipy", "pydantic", "dask", "distributed", "SALib", "pandas", "pyarrow")


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", *args], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def versions() -> dict:
    """Python, platform, each of ``LIBRARIES`` (None if absent), ``pcm_commit`` (None outside a git checkout)
    and ``pcm_dirty`` (True when a tracked file differs from that commit, None if unknown)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in LIBRARIES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    out["pcm_commit"] = _git("rev-parse", "HEAD") or None
    status = _git("status", "--porcelain", "--untracked-files=no") if out["pcm_commit"] else None
    out["pcm_dirty"] = None if status is None else bool(status)
    return out
