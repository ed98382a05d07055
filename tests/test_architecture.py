"""The package structure of docs/architecture.md, held against the code: no import cycles
(function-level imports counted, those under ``TYPE_CHECKING`` aside) and each layer importing
only what the document allows."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> depthnet packages it must never import (docs/architecture.md, "what each package may import")
#: what the live view and the flight records never import (both are observers of a run)
OBSERVERS_NEVER = {
    "station",
    "sim",
    "runtime",
    "drone",
    "training",
    "export",
    "predict",
    "evaluation",
    "data",
    "cli",
}

FORBIDDEN = {
    "follow": {
        "runtime",
        "station",
        "sim",
        "drone",
        "training",
        "export",
        "predict",
        "evaluation",
        "data",
        "models",
        "checkpoint",
        "api",
        "cli",
        "synthetic",
    },
    "drone": {"runtime", "station", "sim", "training", "export", "predict", "evaluation", "data", "models"},
    "runtime": {
        "station",
        "sim",
        "drone",
        "training",
        "export",
        "predict",
        "evaluation",
        "data",
        "api",
        "cli",
    },
    "station": {"training", "export", "sim", "evaluation", "data", "cli"},
    "sim": {"training", "export", "evaluation", "data", "cli"},
    "export": {"station", "sim", "drone", "training", "predict", "cli"},
    "training": {"station", "sim", "drone", "runtime", "export", "predict", "api", "cli"},
    "models": {
        "runtime",
        "station",
        "sim",
        "drone",
        "training",
        "export",
        "predict",
        "evaluation",
        "api",
        "cli",
    },
    "checkpoint": {"models"},
    # the live view and the flight records: below the ground station and the simulator, above the follow core
    "view": OBSERVERS_NEVER,
    "record": OBSERVERS_NEVER,
}


def modules() -> dict[str, Path]:
    out = {}
    for path in (ROOT / "depthnet").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imported(path: Path, name: str, known: dict[str, Path]) -> set[str]:
    """The depthnet modules `name` imports anywhere in its file (TYPE_CHECKING blocks aside),
    with the packages that importing them runs."""
    tree = ast.parse(path.read_text())
    typing_only = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for n in ast.walk(node)
    }
    names: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) - node.level + (path.name == "__init__.py")]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    found: set[str] = set()
    for m in names:
        while m and m not in known:
            m = m.rpartition(".")[0]
        if m and m != name:
            found.add(m)
            parts = m.split(".")
            for i in range(1, len(parts)):  # importing a.b.c runs a and a.b
                parent = ".".join(parts[:i])
                if not name.startswith(parent + "."):
                    found.add(parent)
    found.discard("depthnet") if name != "depthnet" else None
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imported(path, name, known) for name, path in known.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_no_import_cycles(graph):
    assert cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_each_layer_imports_only_what_it_may(graph, layer):
    bad = sorted(
        f"{name} -> {dep}"
        for name, deps in graph.items()
        if package(name) == layer
        for dep in deps
        if package(dep) in FORBIDDEN[layer]
    )
    assert bad == []


def test_no_module_over_600_lines():
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / "depthnet").rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 600
    }
    assert long == {}


def _adapter_calls() -> dict[tuple[str, str], list[ast.Call]]:
    """(module, function) -> the calls ``<...>.adapter.send(...)`` / ``adapter.send(...)`` in it,
    everywhere in the package outside the adapters themselves (depthnet/drone/)."""
    out: dict[tuple[str, str], list[ast.Call]] = {}
    for path in sorted((ROOT / "depthnet").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("depthnet/drone/"):
            continue
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for call in ast.walk(fn):
                f = call.func if isinstance(call, ast.Call) else None
                if isinstance(f, ast.Attribute) and f.attr == "send":
                    owner = f.value.attr if isinstance(f.value, ast.Attribute) else getattr(f.value, "id", "")
                    if owner in ("adapter", "drone"):
                        out.setdefault((rel, fn.name), []).append(call)
    return out


def test_every_command_sent_to_a_drone_is_the_safety_supervisors():
    """The only places that send a velocity to a drone adapter are the ground station's and the
    simulator's setpoint ticks, and what they send is the tick of `Supervisor.velocity` computed
    in the same function: no path from the controller to the motors around the supervisor."""
    calls = _adapter_calls()
    assert set(calls) == {("depthnet/station/flight.py", "tick"), ("depthnet/sim/loop.py", "fly")}
    for (rel, name), sends in calls.items():
        tree = ast.parse((ROOT / rel).read_text())
        fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name)
        src = ast.unparse(fn)
        assert "tick = self.supervisor.velocity(" in src, (rel, name)
        for call in sends:
            assert ast.unparse(call.args[0]) == "tick.command", (rel, name, ast.unparse(call))
