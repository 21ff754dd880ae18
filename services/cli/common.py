"""What every ``pcm`` command group shares: the one-line-error parser and its help with every default, the
number types of its options, the optional packages a command needs, the model parameters of ``--param``, and
the checks of an output directory (writable, not holding another run)."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import re
import sys
from pathlib import Path

from pcm_lib.params import ModelParams
from pcm_lib.scenario import AgentDef


class HelpFormatter(argparse.HelpFormatter):
    """argparse's help with each option's default appended as ``(default: X)``, unless its help says the
    default in words already (a default such as 'one per core' or 'any free port'); None and a flag's
    False are no default to show."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        if ("default" in text or action.default in (None, argparse.SUPPRESS) or flag
                or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (``error: ...``, exit 2) and every default in its help (its
    subcommands' parsers are Parsers too)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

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
    """An output directory that cannot be written, or holds another run (one line, naming it)."""


def _first_new(out: Path) -> Path | None:
    """The outermost directory of ``out`` (itself or a parent) that does not exist yet; None if ``out`` exists."""
    first_new = None
    for p in [out, *out.parents]:
        if p.exists():
            break
        first_new = p
    return first_new


def remove_new(out: Path, first_new: Path | None) -> None:
    """Remove ``out`` and its parents up to ``first_new`` (what ``check_out`` created) while they are empty."""
    if first_new is None:
        return
    for p in [Path(out), *Path(out).parents]:
        try:
            p.rmdir()
        except OSError:  # not empty (the run wrote there), or gone
            return
        if p == first_new:
            return


def check_out(out: Path) -> Path | None:
    """Create ``out`` and write, fsync and remove a probe file of PROBE_BYTES; OutputError if any step fails.

    A directory this check created is removed again when it fails.  Returns the outermost directory it
    created (None: ``out`` existed), for ``remove_new`` when the command then writes nothing there.
    """
    out = Path(out)
    first_new = _first_new(out)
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
        except OSError:
            pass
        remove_new(out, first_new)
        raise OutputError(f"--out {out}: cannot write there: {why}") from None
    return first_new


# a run's files beside its recording set (run.mcap, run.1.mcap, ...): the summary, the trajectory, each
# simulated robot's true poses (appended to), the services' checkpoints, and the credentials files a
# launcher killed by SIGKILL could not remove
RUN_FILES = ("summary.json", "trajectory.json", "truth-*.jsonl", "checkpoints/*.json", "credentials/*")


def run_files(out: Path) -> list[Path]:
    """The files of a former run in ``out``: its recording set and ``RUN_FILES``."""
    from ..runtime.recorder import recording_files

    out = Path(out)
    if not out.is_dir():
        return []
    return recording_files(out / "run.mcap") + [f for pattern in RUN_FILES for f in sorted(out.glob(pattern))]


def check_fresh(out: Path, overwrite: bool) -> None:
    """An ``out`` holding a former run's files is refused (a new run would sit beside them, and ``pcm inspect``
    or ``pcm view`` read a mix), unless ``overwrite``: then those files are removed."""
    held = run_files(out)
    if held and not overwrite:
        names = ", ".join(str(f.relative_to(out)) for f in held)
        raise OutputError(f"--out {out}: holds a former run ({names}); give another --out, or --overwrite to "
                          "replace it")
    for f in held:
        f.unlink()


# the modules of each optional extra of pyproject.toml that a command imports
EXTRAS = {"cozmo": ("pycozmo",), "cluster": ("dask", "distributed", "SALib", "pandas", "pyarrow")}


class MissingExtra(ValueError):
    """A command that needs an optional extra which is not installed (one line: the command to install it)."""


def require_extra(extra: str, what: str) -> None:
    """MissingExtra naming ``what`` needs ``extra``, its absent modules and how to install them, before any
    work; nothing is imported here."""
    absent = [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]
    if absent:
        raise MissingExtra(f"{what} needs the {extra} extra ({', '.join(absent)} not installed); install it with: "
                           f"bash scripts/bootstrap.sh {extra}  (or: pip install 'pcm[{extra}]')")


# a kind on an entity's line that is not the model's: a person is said in the agent's own table instead
_ENTITY_KIND = re.compile(r"entities\.\d+\.kind: Input should be 'agent' or 'object'")


def refusal(exc: Exception) -> str:
    """The one line that refuses ``exc``: ``error: ...``, with the fix where a scenario's error has one the
    model's own words do not say (``kind = "human"`` on an entity's line)."""
    hint = (' (a person playing an agent is kind = "human" in its [[agents]] table, docs/web.md)'
            if _ENTITY_KIND.search(str(exc)) else "")
    return f"error: {exc}{hint}"


def extra_present(extra: str, what: str) -> bool:
    """Whether ``extra`` is installed; if not, ``require_extra``'s line is said on stderr (the command then
    exits 2)."""
    try:
        require_extra(extra, what)
    except MissingExtra as exc:
        print(f"error: {exc}", file=sys.stderr)
        return False
    return True


def model_params(items: list[str] | None) -> tuple[tuple[str, object], ...]:
    """``--param KEY=VALUE`` pairs (``node.parse_params``), each a ModelParams field with a value it takes;
    else a ValueError naming ``--param KEY`` (a per-agent scenario field such as ``dp`` is said to be one)."""
    from pydantic import ValidationError

    from ..runtime.node import parse_params

    params = parse_params(items)
    for key, value in params:
        if key not in ModelParams.model_fields:
            if key in AgentDef.model_fields:
                raise ValueError(f"--param {key}: not a ModelParams field ({key} is set per agent, in the scenario "
                                 "file's [[agents]] table or a condition's)")
            raise ValueError(f"--param {key}: not a ModelParams field; the fields are {', '.join(ModelParams.model_fields)}")
        try:
            ModelParams(**{key: value})
        except ValidationError as exc:
            raise ValueError(f"--param {key}={value!r}: {exc.errors()[0]['msg'].removeprefix('Value error, ')}") \
                from None
    return params
