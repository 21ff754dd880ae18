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


def upward_imports() -> dict[str, set[str]]:
    """Every services module's imports of a higher layer than its own, by module."""
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / "services").rglob("*.py")):
        name = module_name(path)
        layer = name.split(".")[1] if name.count(".") else None
        if layer not in RANK:
            continue
        for imp in imported(path):
            parts = imp.split(".")
            if parts[0] == "services" and len(parts) > 1 and parts[1] in RANK and RANK[parts[1]] > RANK[layer]:
                out.setdefault(name, set()).add(parts[1])
    return out


def test_pcm_lib_imports_nothing_of_the_services():
    offending = {module_name(p): sorted(i for i in imported(p) if i.split(".")[0] == "services")
                 for p in (ROOT / "pcm_lib").rglob("*.py")}
    assert not {m: i for m, i in offending.items() if i}


def test_services_import_down_their_layers_but_for_the_named_composers():
    found = upward_imports()
    assert "services.runtime.node" in found  # the walk sees the composers' imports
    extra = {m: sorted(layers - COMPOSERS.get(m, set())) for m, layers in found.items()}
    assert not {m: layers for m, layers in extra.items() if layers}, "an import runs up a layer"
