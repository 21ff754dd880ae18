"""Reading a TOML file that a user hands a command (a robots file, a sweep's spec).

One reader, so every such file fails the same way: one line naming the file and
what is wrong with it, in the error type of the file's own kind.
"""

from __future__ import annotations

import tomllib
from pathlib import Path


def read_toml(path: str | Path, error: type[Exception] = ValueError, what: str = "file") -> dict:
    """The tables of the TOML file at ``path``; ``error`` with one line naming the file (as ``what``:
    'robots file', ...) if it is missing, unreadable or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not valid TOML: not UTF-8 text") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
