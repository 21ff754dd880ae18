"""The ``pcm`` command and its subcommands, one module per command group.

- run.py: ``run`` (a run of a scenario, every service in its own process over Zenoh, or
  ``--transport inproc`` / ``direct``, or one service alone with ``--service``), ``human`` (a person in an
  agent's place on a running bus, from a web page), ``estop`` (every robot on a router stopped);
- science.py: ``experiment``, ``reproduce``, ``report`` (trials over conditions, the paper's four
  situations, statistics and figures) and ``sweep`` (designs over model parameters on Dask);
- tools.py: ``view`` (a spectator's page, live or from a recording), ``inspect`` (a per-tick table of a
  recording), ``explain`` (one decision in words and numbers), ``replay`` (robots re-enact a recording);
- robots.py: ``markers`` and ``calibrate`` (physical robots, docs/robots.md);
- common.py: the parser, the number types of the options, the output-directory check.

Every command that joins a router takes the same connection options
(``bus.connection_args``).  Bad input is refused before any work, with one
line ``error: ...`` naming the argument or field, and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import robots, run, science, tools
from .common import Parser

# each adds one subcommand's parser; this order is the order of ``pcm --help``
COMMANDS = (run.add_run, run.add_estop, run.add_human, science.add_experiment, science.add_reproduce,
            science.add_report, tools.add_view, robots.add_markers, robots.add_calibrate, tools.add_replay,
            science.add_sweep, tools.add_inspect, tools.add_explain)


def build_parser() -> argparse.ArgumentParser:
    """The ``pcm`` parser with every subcommand."""
    parser = Parser(prog="pcm", description="Projective Consciousness Model agents")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """``pcm``: parse ``argv`` and run its subcommand; the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:  # Ctrl-C before a command's own handler is in place (a run's is, once it starts)
        print("# interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:  # `pcm explain ... | head`: the reader has what it wanted
        # the interpreter flushes stdout again at exit; point it at /dev/null so that flush cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


__all__ = ["build_parser", "main"]
