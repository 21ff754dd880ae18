"""Imports run down the layers of docs/architecture.md, read with ``ast`` (lazy imports included).

pcm_lib imports nothing of services.  Among the services, a layer imports only its own and
those below: runtime (0); world, perception, agent, cozmo_gateway (1); science, ui, tools (2);
cli (3).  The exceptions are named: the modules that compose a run (``node``, ``launcher``,
``inproc``) start the services and their taps, and the person's page serves the ui's assets.
"""

from __future__ import annotations

from pathlib import Path

from test_cozmo_layers import imported, module_name

ROOT = Path(__file__).resolve().parents[1]
RANK = {"runtime": 0, "world": 1, "perception": 1, "agent": 1, "cozmo_gateway": 1,
        "science": 2, "ui": 2, "tools": 2, "cli": 3}
#: module -> the higher layers it may import
COMPOSERS = {
    "services.runtime.node": {"world", "perception", "agent", "cozmo_gateway", "tools"},
    "services.runtime.inproc": {"world", "perception", "agent", "tools"},
    "services.runtime.launcher": {"agent", "cozmo_gateway", "ui"},
    "services.agent.person_page": {"ui"},
}


def upward_imports(root: Path = ROOT) -> dict[str, set[str]]:
    """Every services module's imports of a higher layer than its own, by module (under ``root``)."""
    out: dict[str, set[str]] = {}
    for path in sorted((root / "services").rglob("*.py")):
        name = module_name(path, root)
        layer = name.split(".")[1] if name.count(".") else None
        if layer not in RANK:
            continue
        for imp in imported(path, root):
            parts = imp.split(".")
            if parts[0] == "services" and len(parts) > 1 and parts[1] in RANK and RANK[parts[1]] > RANK[layer]:
                out.setdefault(name, set()).add(parts[1])
    return out


def upward_violations(root: Path = ROOT) -> dict[str, list[str]]:
    """The upward imports of modules under ``root`` that are not a named composer's: by module, the layers."""
    extra = {m: sorted(layers - COMPOSERS.get(m, set())) for m, layers in upward_imports(root).items()}
    return {m: layers for m, layers in extra.items() if layers}


def pcm_lib_violations(root: Path = ROOT) -> dict[str, list[str]]:
    """The imports of services by pcm_lib's modules under ``root``, by module."""
    offending = {module_name(p, root): sorted(i for i in imported(p, root) if i.split(".")[0] == "services")
                 for p in (root / "pcm_lib").rglob("*.py")}
    return {m: i for m, i in offending.items() if i}


def test_pcm_lib_imports_nothing_of_the_services():
    assert not pcm_lib_violations()


def test_services_import_down_their_layers_but_for_the_named_composers():
    assert "services.runtime.node" in upward_imports()  # the walk sees the composers' imports
    assert not upward_violations(), "an import runs up a layer"


def test_the_checks_catch_a_forbidden_import_in_a_module_of_the_tree(tmp_path):
    """The same walks over a copy of the tree's layout with one module that breaks each rule: each is
    found, by module and layer; an allowed import (down a layer, a composer's) is not."""
    def module(rel: str, text: str) -> None:
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)

    module("services/runtime/recorder.py", "from ..ui.view import ViewService\n")  # up two layers
    module("services/world/probe.py", "def f():\n    import services.science.sweep\n")  # lazily, absolute
    module("services/science/fine.py", "from ..runtime import bus\nfrom services.world import service\n")
    module("services/runtime/inproc.py", "from ..world.service import WorldService\n")  # a composer's
    module("pcm_lib/mind.py", "def f():\n    from services.runtime.bus import Hub\n")
    module("pcm_lib/pure.py", "import numpy\nfrom . import mind\n")
    assert upward_violations(tmp_path) == {"services.runtime.recorder": ["ui"], "services.world.probe": ["science"]}
    assert pcm_lib_violations(tmp_path) == {"pcm_lib.mind": ["services.runtime.bus", "services.runtime.bus.Hub"]}
