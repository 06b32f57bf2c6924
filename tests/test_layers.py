"""The package's import graph: dependencies point one way and form no cycle.

Layers, lowest first: ``controller`` (maths: no I/O, no pymavlink) ← ``sim`` (the plant,
scenarios and the wire layer ``sim.wire`` both sides speak) ← ``bridge`` (the daemon,
replay, SITL orchestration, the command line) ← ``benchmarks``. A module may import its
own layer or a lower one. Every import counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("controller", "sim", "bridge", "benchmarks")
#: What pure maths must not reach for.
IO_MODULES = ("pymavlink", "socket", "serial", "select", "subprocess", "time", "threading",
              "asyncio", "tomllib")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports_of(path: Path, *, named_only: bool = False) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved);
    ``named_only``: only the modules named in the statements, not ``from m import x``'s
    ``m.x`` candidates."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            if not named_only:  # `from pkg import sub` imports the submodule pkg.sub if any
                out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def project_graph() -> dict[str, set[str]]:
    files = [p for layer in LAYERS for p in (ROOT / layer).rglob("*.py")]
    names = {module_name(p): p for p in files}
    graph: dict[str, set[str]] = {}
    for mod, path in names.items():
        # a submodule imports its parent packages first in any case: not an edge
        graph[mod] = {m for m in imports_of(path)
                      if m in names and m != mod and not mod.startswith(m + ".")}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first = last), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        colour[n] = GREY
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if colour.get(m, BLACK) == GREY:
                return stack[stack.index(m):] + [m]
            if colour.get(m) == WHITE and (c := visit(m)):
                return c
        stack.pop()
        colour[n] = BLACK
        return None

    for n in sorted(graph):
        if colour[n] == WHITE and (c := visit(n)):
            return c
    return None


def layer_of(mod: str) -> int:
    return LAYERS.index(mod.split(".")[0])


#: bridge/'s sub-packages, lowest first: each may import those before it (and sim,
#: controller), never one after it.
BRIDGE_ORDER = ("core", "gcs", "daemon", "replay", "sitl", "analysis", "cli")


def bridge_rank(mod: str) -> int | None:
    parts = mod.split(".")
    if parts[0] != "bridge" or len(parts) < 2:
        return None
    return BRIDGE_ORDER.index(parts[1]) if parts[1] in BRIDGE_ORDER else -1


@pytest.fixture(scope="module")
def graph():
    return project_graph()


def test_the_graph_sees_the_packages(graph):
    # guards the test itself: an empty or unresolved graph would pass everything below
    assert {"controller.adaptive", "sim.plant", "sim.wire.codecs", "bridge.core.bridge",
            "bridge.cli.main"} <= set(graph)
    assert "sim.wire.codecs" in graph["bridge.core.bridge"]
    assert "controller.adaptive" in graph["sim.scenario"]


def test_dependencies_point_down_the_layers(graph):
    upward = sorted(f"{a} imports {b}" for a, deps in graph.items() for b in deps
                    if layer_of(b) > layer_of(a))
    assert not upward, "imports against the layering " + " < ".join(LAYERS) + ":\n" + \
        "\n".join(upward)


def test_bridge_sub_packages_import_downwards(graph):
    strays = sorted(m for m in graph if m.startswith("bridge.") and bridge_rank(m) == -1)
    assert not strays, f"modules of bridge/ outside its sub-packages {BRIDGE_ORDER}: {strays}"
    upward = sorted(f"{a} imports {b}" for a, deps in graph.items() for b in deps
                    if (ra := bridge_rank(a)) is not None and (rb := bridge_rank(b)) is not None
                    and rb > ra)
    assert not upward, "imports against bridge's order " + " < ".join(BRIDGE_ORDER) + ":\n" + \
        "\n".join(upward)


def test_the_bridge_order_check_fails_on_an_upward_import():
    # the check above, on a made-up graph: core importing cli must be caught
    fake = {"bridge.core.x": {"bridge.cli.main"}, "bridge.cli.main": {"bridge.core.x"}}
    up = [(a, b) for a, deps in fake.items() for b in deps if bridge_rank(b) > bridge_rank(a)]
    assert up == [("bridge.core.x", "bridge.cli.main")]


def test_no_import_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " → ".join(cycle)


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"a"}}) == ["a", "a"]


def test_controller_is_free_of_io():
    bad = []
    for path in (ROOT / "controller").rglob("*.py"):
        for mod in imports_of(path):
            if mod.split(".")[0] in IO_MODULES:
                bad.append(f"{module_name(path)} imports {mod}")
    assert not bad, "\n".join(bad)


def test_every_import_of_the_project_names_a_module_that_exists():
    # a stale name (a module moved away) fails only when its line runs: catch it here
    files = [p for layer in LAYERS for p in (ROOT / layer).rglob("*.py")]
    files += list((ROOT / "tests").glob("*.py"))
    names = {module_name(p) for layer in LAYERS for p in (ROOT / layer).rglob("*.py")}
    missing = sorted(f"{p.relative_to(ROOT)} imports {m}" for p in files
                     for m in imports_of(p, named_only=True)
                     if m.split(".")[0] in LAYERS and m not in names)
    assert not missing, "\n".join(missing)
