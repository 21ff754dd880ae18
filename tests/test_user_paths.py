"""The paths a new user takes through ``pcm``: an extra not installed, ``--help``, an ``--out`` used twice, a
router that cannot be joined, a file that is not a recording or is cut short, a misplaced parameter.  Each
either works or says in one line what is wrong and how to mend it (exit 2).  Every case runs the real CLI
(``python -m services.cli``) on real files."""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import tomllib
from pathlib import Path

import pytest

from services.cli import build_parser
from services.cli.common import EXTRAS
from services.runtime.procs import free_port
from test_cli import pcm, refused
from test_foxglove import short_scenario

ROOT = Path(__file__).parent.parent


def pcm_without(modules: list[str], *args: str) -> subprocess.CompletedProcess:
    """``pcm ARGS`` in a fresh interpreter where ``modules`` cannot be imported (``sys.modules[name] = None``,
    Python's own way to make an import fail), as on a machine without the extra that holds them."""
    code = (f"import sys\nfor m in {modules!r}: sys.modules[m] = None\n"
            "from services.cli import main\nsys.exit(main(sys.argv[1:]))")
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


# --- optional extras --------------------------------------------------------------------------------------


def test_the_cli_knows_each_extras_modules_as_pyproject_declares_them():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for extra, modules in EXTRAS.items():
        dists = {re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0].lower() for d in declared[extra]}
        assert dists == {m.lower() for m in modules}, extra


@pytest.mark.parametrize("absent, args, what, extra", [
    (["pycozmo"], ["run", "situation1", "--condition", "dp3", "--robots",
                   "services/cozmo_gateway/robots.example.toml"], "--robots", "cozmo"),
    (["pycozmo"], ["replay", "run.mcap", "--robots", "services/cozmo_gateway/robots.example.toml"],
     "pcm replay", "cozmo"),
    (["pycozmo"], ["calibrate", "--robot", "127.0.0.1:5551"], "pcm calibrate --robot", "cozmo"),
    (["distributed"], ["sweep", "docs/sweeps/calibration.toml"], "pcm sweep", "cluster"),
    (["SALib", "pandas"], ["sweep", "--analyse", "nowhere"], "pcm sweep", "cluster"),
])
def test_a_missing_extra_is_named_with_the_command_that_installs_it(tmp_path, absent, args, what, extra):
    out = tmp_path / "out"
    line = refused(pcm_without(absent, *args, "--out", str(out)), what, f"the {extra} extra", absent[0],
                   f"bash scripts/bootstrap.sh {extra}", f"pip install 'pcm[{extra}]'")
    assert line.startswith(f"error: {what} needs")
    assert not out.exists()


def test_the_environment_without_its_extra_names_it():
    code = "import sys\nsys.modules['gymnasium'] = None\nfrom pcm_lib.env import parallel_env"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: pcm_lib.env needs the env extra (gymnasium is not installed)")
    assert "bash scripts/bootstrap.sh env" in last and "pip install 'pcm[env]'" in last


# --- --help ---------------------------------------------------------------------------------------------


def subcommands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_option_of_every_command_has_help_that_shows_its_default():
    for name, parser in subcommands().items():
        text = re.sub(r"\s", "", parser.format_help())  # the help as printed, its wrapping undone
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            label = f"pcm {name} {'/'.join(action.option_strings) or action.dest}"
            assert action.help, f"{label}: no help"
            shown = " ".join(parser._get_formatter()._expand_help(action).split())
            assert re.sub(r"\s", "", shown) in text, label
            flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
            if action.default is not None and not flag and action.option_strings:
                assert "default" in shown and str(action.default) in shown, f"{label}: default not shown: {shown}"


def test_run_help_as_printed_says_the_defaults():
    r = pcm("run", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for default in ("(default: zenoh)", "(default: 10.0)", "(default: 0.5)", "(default: lockstep)", "(default: 0)",
                    "(default: fast)", "(default: the scenario's first)", "--overwrite"):
        assert default in text, default
    r = pcm("experiment", "--help")
    text = " ".join(r.stdout.split())
    assert "(default: 100)" in text and "one per core, here" in text


# --- an --out that holds a run ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A finished run's folder: 12 ticks of situation 1 on the in-process bus (run.mcap, summary.json,
    trajectory.json)."""
    tmp = tmp_path_factory.mktemp("recorded")
    out = tmp / "run"
    r = pcm("run", short_scenario(tmp, "situation1", 12), "--condition", "dp3", "--transport", "inproc",
            "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "run.mcap, summary.json, trajectory.json in" in r.stdout.splitlines()[-1]
    return out


def test_an_out_holding_a_run_is_refused_unless_overwrite_which_replaces_it(tmp_path, recorded):
    out = tmp_path / "run"
    out.mkdir()
    for f in recorded.iterdir():
        (out / f.name).write_bytes(f.read_bytes())
    (out / "notes.txt").write_text("mine")
    (out / "truth-agent1.jsonl").write_text('{"t": 0.0}\n')  # a simulated robot's log, appended to by a run
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "agent1.json").write_text("{}")
    (out / "credentials").mkdir()  # left by a launcher killed with SIGKILL
    (out / "credentials" / "router").write_text("router:stale\n")

    def files() -> dict:
        return {str(f.relative_to(out)): f.read_bytes() for f in out.rglob("*") if f.is_file()}

    before = files()
    line = refused(pcm("run", "situation1", "--transport", "direct", "--out", str(out)), f"--out {out}",
                   "run.mcap, summary.json, trajectory.json, truth-agent1.jsonl, checkpoints/agent1.json, "
                   "credentials/router",
                   "--overwrite")
    assert "holds a former run" in line
    assert files() == before  # nothing touched
    # a bad option with --overwrite removes nothing either: the checks come first
    refused(pcm("run", "situation1", "--transport", "direct", "--param", "dp=3", "--overwrite", "--out", str(out)))
    assert files() == before
    r = pcm("run", "situation1", "--transport", "direct", "--overwrite", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert sorted(files()) == ["notes.txt", "summary.json", "trajectory.json"]
    assert json.loads((out / "summary.json").read_text())["transport"] == "direct"
    last = r.stdout.splitlines()[-1]
    assert last.endswith(f"summary.json, trajectory.json in {out}") and "run.mcap" not in last
    r = pcm("inspect", str(out))
    assert r.returncode == 2 and "no such file" in r.stderr  # the old recording is gone, not shown as this run's


def test_a_router_that_cannot_be_joined_leaves_no_out(tmp_path):
    out = tmp_path / "a" / "run"
    r = pcm("run", "situation1", "--connect", f"tcp/127.0.0.1:{free_port()}", "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.strip().startswith("error: cannot open a Zenoh session") and "Traceback" not in r.stderr
    assert not (tmp_path / "a").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert pcm("run", "situation1", "--connect", f"tcp/127.0.0.1:{free_port()}", "--out", str(kept)).returncode == 2
    assert kept.is_dir()  # a folder the user made stays


# --- pcm inspect on a file that is not a recording, or is cut short ----------------------------------------


def test_inspect_refuses_a_file_that_is_not_mcap(tmp_path, recorded):
    bad = tmp_path / "run.mcap"
    bad.write_text('{"not": "a recording"}\n')
    refused(pcm("inspect", str(bad)), str(bad), "not an MCAP recording")
    text = tmp_path / "trajectory.json"
    text.write_bytes((recorded / "trajectory.json").read_bytes())
    refused(pcm("inspect", str(text)), "not an MCAP recording")


def test_inspect_of_a_cut_recording_shows_what_is_whole_and_says_the_tail_is_torn(tmp_path, recorded):
    whole = pcm("inspect", str(recorded / "run.mcap"))
    assert whole.returncode == 0, whole.stderr
    assert whole.stdout.splitlines()[-1] == "# 12 ticks, agents agent1, agent2"
    data = (recorded / "run.mcap").read_bytes()
    cut = tmp_path / "run.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = pcm("inspect", str(cut))
    assert r.returncode == 0, r.stderr
    *table, count, note = r.stdout.splitlines()
    ticks = [int(line.split()[0]) for line in table[1:]]
    assert 0 < len(ticks) < 12 and ticks == list(range(len(ticks)))
    assert count == f"# {len(ticks)} ticks, agents agent1, agent2"
    assert note == (f"# run.mcap: its tail is torn (an unfinished record) after tick {ticks[-1]}; "
                    "the ticks after it are not in the recording")
    whole_rows = whole.stdout.splitlines()[1:-1]
    assert table[1:-1] == whole_rows[: len(ticks) - 1]  # the ticks before the torn one, as the whole file has them


# --- wording -------------------------------------------------------------------------------------------------


def test_a_per_agent_field_given_as_a_param_is_said_to_be_one(tmp_path):
    out = tmp_path / "run"
    refused(pcm("run", "situation1", "--param", "dp=3", "--out", str(out)),
            "--param dp: not a ModelParams field", "set per agent", "[[agents]]")
    line = refused(pcm("experiment", "situation1", "--param", "no_such=1", "--out", str(out)),
                   "--param no_such: not a ModelParams field", "turn_deg")
    assert "invalid scenario" not in line
    refused(pcm("run", "situation1", "--param", "fov_h_deg=500", "--out", str(out)), "--param fov_h_deg=500",
            "less than 180")
    assert not out.exists()


def test_a_person_on_an_entity_line_is_pointed_to_the_agents_table(tmp_path):
    text = (ROOT / "pcm_lib" / "scenarios" / "situation1.toml").read_text()
    old = '{ name = "agent2", kind = "agent"'
    assert old in text
    bad = tmp_path / "human.toml"
    bad.write_text(text.replace(old, '{ name = "agent2", kind = "human"', 1))
    refused(pcm("run", str(bad), "--out", str(tmp_path / "run")), "entities.1.kind",
            'kind = "human" in its [[agents]] table')


def test_an_experiment_shows_its_progress_bar_on_a_terminal_only(tmp_path):
    args = [short_scenario(tmp_path, "situation1", 25), "--trials", "2", "--jobs", "1", "--mechanism-trials", "0"]
    r = pcm("experiment", *args, "--out", str(tmp_path / "pipe"))
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and "run/s" not in r.stderr and "s/run" not in r.stderr, r.stderr[:300]
    assert (tmp_path / "pipe" / "metrics.csv").exists()
    primary, secondary = pty.openpty()  # stderr a terminal of 100 columns: the bar is drawn there
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    try:
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", "experiment", *args, "--out",
                                 str(tmp_path / "tty")], stdout=subprocess.DEVNULL, stderr=secondary, cwd=ROOT)
        os.close(secondary)  # the child holds the terminal's other end now: its exit ends the reads
        seen = b""
        while True:
            try:
                chunk = os.read(primary, 65536)
            except OSError:  # EIO: the other end is closed, all read
                break
            if not chunk:
                break
            seen += chunk
        assert proc.wait(timeout=120) == 0
    finally:
        os.close(primary)
    assert b"\r" in seen and b"6/6" in seen, seen[-300:]
