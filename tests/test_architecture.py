"""Static checks of the package's structure (docs/architecture.md): no import circle between
modules, no import against the direction of the rooms, no module over 600 lines, no function
body (docstring and statements, not the signature) longer than 100 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "graycal"
MAX_FUNCTION_LINES = 100
MAX_MODULE_LINES = 600

# room -> rooms it may import (besides itself); a room is graycal.<first part>
ALLOWED = {
    "_numba": set(),
    "errors": set(),
    "geometry": {"errors"},
    "models": {"errors", "geometry"},
    "estimate": {"_numba", "errors", "geometry", "models", "data.recording"},
    "report": {"errors", "estimate.run_record", "geometry", "models"},
    "data": {"errors", "geometry", "models"},
    "targets": {"_numba", "data", "errors", "geometry", "models"},
    "sim": {"_numba", "data.images", "data.recording", "errors", "geometry", "models", "targets"},
    "console": set(),
    "workflow": {"data", "errors", "estimate", "models", "report", "targets"},
    "demo": {"data", "errors", "estimate", "geometry", "models", "report", "sim", "workflow"},
    "evaluate": {"data", "errors", "estimate", "geometry", "models", "report", "sim", "targets"},
    "cli": {"console", "data", "demo", "errors", "estimate", "evaluate", "models", "report", "sim", "workflow"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = p.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """graycal modules ``name`` imports anywhere in its file (also inside functions)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                if sub in modules:
                    found.add(sub)
                elif mod in modules:
                    found.add(mod)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in modules}
    found.discard(name)
    return {m for m in found if m.startswith("graycal")}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_import_circle():
    graph = _graph()
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    circles = []

    def visit(v: str, stack: list[str]) -> None:
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w == "graycal" or w not in graph:
                continue
            if state.get(w) == 1:
                circles.append(stack[stack.index(w) :] + [w])
            elif w not in state:
                visit(w, stack)
        stack.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v, [])
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def test_imports_follow_the_rooms():
    bad = []
    for a, targets in _graph().items():
        ra = _room(a)
        if ra not in ALLOWED:
            continue
        for b in targets:
            rb = _room(b)
            if rb in ("", ra):
                continue
            sub = ".".join(b.split(".")[1:3])
            if rb not in ALLOWED[ra] and sub not in ALLOWED[ra]:
                bad.append(f"{a} imports {b}")
    assert not bad, "imports against the rooms' direction (docs/architecture.md): " + "; ".join(sorted(bad))


def test_the_rooms_form_no_circle():
    """The rooms' own graph (an import of one module of a room counts for the room) has no
    circle: the arrows of docs/architecture.md point one way."""
    edges = {r: {a.split(".")[0] for a in allowed} for r, allowed in ALLOWED.items()}
    for a, targets in _graph().items():
        edges.setdefault(_room(a), set()).update(_room(b) for b in targets if _room(b) not in ("", _room(a)))
    done: set[str] = set()

    def visit(room: str, path: list[str]) -> None:
        assert room not in path, "rooms in a circle: " + " -> ".join(path[path.index(room) :] + [room])
        if room not in done:
            for nxt in sorted(edges.get(room, ())):
                visit(nxt, path + [room])
            done.add(room)

    for room in sorted(edges):
        visit(room, [])


def test_every_room_is_declared():
    rooms = {_room(m) for m in _modules()} - {""}
    assert rooms <= set(ALLOWED), f"rooms missing from ALLOWED and docs/architecture.md: {sorted(rooms - set(ALLOWED))}"


def test_no_module_over_600_lines():
    long = {
        name: n for name, path in _modules().items() if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by idea): {long}"


def test_no_function_over_100_lines():
    long = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.body[0].lineno + 1  # the body: a typer command's option list is not logic
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name} ({n} lines)")
    assert not long, "functions over 100 lines: " + ", ".join(long)


@pytest.mark.parametrize("room", ["estimate", "models", "geometry", "sim", "report"])
def test_core_does_not_reach_cli_or_io_writers(room):
    """The numerical core never imports the CLI, the console or the workflow."""
    for a, targets in _graph().items():
        if _room(a) == room:
            assert not {t for t in targets if _room(t) in ("cli", "console", "workflow", "demo", "evaluate")}, a
