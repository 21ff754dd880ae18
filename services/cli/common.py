"""What every ``pcm`` command group shares: the one-line-error parser, the number types of its options, and
the check that an output directory can be written."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: ``error: ...``, exit 2."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message}\n")


def number(kind: type, low: float, strict: bool = False, high: float | None = None):
    """An argparse type: a finite ``kind`` >= low (> low if ``strict``), <= high."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}") from None
        if not math.isfinite(value) or value < low or (strict and value == low) or (high is not None and value > high):
            bound = f"> {low}" if strict else f">= {low}"
            raise argparse.ArgumentTypeError(
                f"{text!r} must be a finite number {bound}" + (f" and <= {high}" if high is not None else ""))
        return value

    parse.__name__ = kind.__name__
    return parse


NATURAL = number(int, 0)  # a seed, a tick
COUNT = number(int, 1)
PORT = number(int, 0, high=65535)
SECONDS = number(float, 0.0, strict=True)
PROBE_BYTES = 64 * 1024  # room an output directory needs to be worth starting a run in


class OutputError(ValueError):
    """An output directory that cannot be written (one line, naming it)."""


def check_out(out: Path) -> None:
    """Create ``out`` and write, fsync and remove a probe file of PROBE_BYTES; OutputError if any step fails.

    A directory this check created is removed again when it fails.
    """
    out = Path(out)
    first_new = None
    for p in [out, *out.parents]:
        if p.exists():
            break
        first_new = p
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    probe = out / f".pcm-probe-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as f:
            f.write(b"\0" * PROBE_BYTES)
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as exc:
        why = "a parent is not a directory" if isinstance(exc, (NotADirectoryError, FileExistsError)) else (
            exc.strerror or str(exc))
        try:
            probe.unlink(missing_ok=True)
            if first_new is not None:
                for p in [out, *out.parents]:
                    p.rmdir()
                    if p == first_new:
                        break
        except OSError:
            pass
        raise OutputError(f"--out {out}: cannot write there: {why}") from None
