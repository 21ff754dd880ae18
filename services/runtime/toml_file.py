"""Reading a TOML file that a user hands a command (a robots file, a sweep's spec, a marker map, a
camera's calibration).

One reader, so every such file fails the same way: one line naming the file, the
field and what is wrong with it, in the error type of the file's own kind.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def read_toml(path: str | Path, error: type[Exception] = ValueError, what: str = "file",
              missing: str = "") -> dict:
    """The tables of the TOML file at ``path``; ``error`` with one line naming the file (as ``what``:
    'robots file', ...) if it is missing (followed by ``missing``, what to do then), unreadable or
    not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: no such {what}" + (f" ({missing})" if missing else "")) from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not valid TOML: not UTF-8 text") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None


def load_toml(path: str | Path, parse: Callable[[dict], T], error: type[Exception], what: str,
              missing: str = "") -> T:
    """``parse`` of the TOML file at ``path`` (``read_toml``); an ``error`` of ``parse``, which names the
    field and the problem, gets the file in front: 'FILE: FIELD: PROBLEM'."""
    data = read_toml(path, error, what, missing)
    try:
        return parse(data)
    except error as exc:
        raise error(f"{path}: {exc}") from None
