"""The robot core never imports the simulator: every import of every module of
services/cozmo_gateway outside sim/ (lazy ones inside functions included), read with ``ast``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "services" / "cozmo_gateway"
SIM = "services.cozmo_gateway.sim"


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path, root: Path = ROOT) -> set[str]:
    """Every module an import statement of ``path`` names (a ``from X import y`` names X and X.y)."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - (node.level - 1)])
                source = f"{base}.{node.module}" if node.module else base
            else:
                source = node.module or ""
            out.add(source)
            out.update(f"{source}.{a.name}" for a in node.names)
    return out


def core_modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "sim" not in p.relative_to(PACKAGE).parts[:-1])


def in_sim(module: str) -> bool:
    return module == SIM or module.startswith(SIM + ".")


def test_the_walk_sees_the_core_and_resolves_relative_imports(tmp_path):
    names = {p.relative_to(PACKAGE).as_posix() for p in core_modules()}
    assert {"geometry.py", "robot.py", "fusion.py", "controller.py", "gateway.py", "main.py"} <= names
    assert not any(n.startswith("sim/") for n in names)
    # the resolution itself: the same statements as a core module could write, in a copy of the tree's layout
    fake = tmp_path / "services" / "cozmo_gateway"
    fake.mkdir(parents=True)
    probe = fake / "probe.py"
    probe.write_text("from .sim.camera import SimCamera\n"
                     "def f():\n    from . import sim\n    from ..cozmo_gateway.sim import drive\n")
    found = imported(probe, root=tmp_path)
    assert {"services.cozmo_gateway.sim.camera", "services.cozmo_gateway.sim",
            "services.cozmo_gateway.sim.drive"} <= found


@pytest.mark.parametrize("path", core_modules(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_a_core_module_imports_nothing_from_the_simulator(path):
    bad = sorted(m for m in imported(path) if in_sim(m))
    assert not bad, f"{path.relative_to(ROOT)} imports the simulator: {bad}"
