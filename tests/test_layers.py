"""The package's layers (primitives -> tasks -> scripted policies -> cards and results -> learners -> harness
-> benchmarks and outer loop -> faces)
import only downward: read from every module's import statements, without importing anything."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "fixture_bench"

LAYERS = {
    # primitives know nothing of tasks or learning (docs/layout.md)
    "primitives": ("fixture_bench.io", "fixture_bench.scene", "fixture_bench.vector", "fixture_bench.bandits",
                   "fixture_bench.progress"),
    "tasks": ("fixture_bench.tasks",),
    "scripted policies": ("fixture_bench.scripted",),
    # the task cards are data about tasks (checked against the registered envs and the scripted policies' names);
    # result files are checked against the cards' metrics
    "cards and results": ("fixture_bench.cards", "fixture_bench.results"),
    # a learner reads its run's card to rebuild the envs on resume, so it sits above the cards
    "learners": ("fixture_bench.learners",),
    "harness": ("fixture_bench.harness",),
    "benchmarks and outer loop": ("fixture_bench.benchmarks", "fixture_bench.outer"),
    "faces": ("fixture_bench.cli",),
}
# modules kept at the names they had before the structure move (docs/moves.md): each only re-exports its new home
COMPAT = {"fixture_bench._compat", "fixture_bench.fixtures", "fixture_bench.potential_field", "fixture_bench.agents",
          "fixture_bench.impedance", "fixture_bench.meshes", "fixture_bench.vulkan_check", "fixture_bench.vec",
          "fixture_bench.single_env", "fixture_bench.record", "fixture_bench.bench", "fixture_bench.robustness",
          "fixture_bench.evidence", "fixture_bench.demo", "fixture_bench.bandits.bench", "fixture_bench.leaderboard_io",
          "fixture_bench.harness.results"}
ORDER = list(LAYERS)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str):
    best = None
    for layer, prefixes in LAYERS.items():
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > len(best[1])):
                best = (layer, p)
    return None if best is None else best[0]


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


MODULES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_has_a_layer():
    assert [str(p) for p in MODULES if _layer(_module_name(p)) is None and _module_name(p) != "fixture_bench"
            and _module_name(p) not in COMPAT] == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG.parent)))
def test_imports_go_only_downward(path):
    me = _module_name(path)
    mine = _layer(me)
    if mine is None or me in COMPAT:  # the package's __init__ (registers the tasks) and the old names
        return
    up = []
    for name in _imports(path):
        if name.split(".")[0] in ("baselines", "tests", "studies", "scripts"):
            up.append(f"{name} (baselines/, studies/, scripts/ and tests/ are never imported)")
            continue
        if not name.startswith("fixture_bench."):
            continue
        theirs = _layer(name)
        if theirs is not None and ORDER.index(theirs) > ORDER.index(mine):
            up.append(f"{name} ({theirs})")
    assert up == [], f"{me} ({mine}) imports from layers above it: {up}"


def test_bandits_know_no_simulator():
    for path in (PKG / "bandits").rglob("*.py"):
        bad = {n for n in _imports(path) if n.split(".")[0] in ("sapien", "mani_skill", "torch")
               or n.startswith("fixture_bench.tasks")}
        assert bad == set(), f"{path.name} imports {sorted(bad)}"
