"""The layout rules of docs/contracts.md, checked over the import graph of pixart_cli.

Every ``import`` / ``from ... import`` of a pixart_cli module counts, at module level or inside a
function, except those under ``if TYPE_CHECKING:`` (they never run). The rules:

1. the numeric core and the shared modules (layer 0) import no stage, orchestrator or command;
2. a stage (layer 1) imports no command and no orchestrator, and from another stage only its
   entry point ``pixart_cli.<stage>.stage`` or its package face ``pixart_cli.<stage>``;
3. an orchestrator (nightly) imports no command, and of the stages only entry points and faces;
4. no import circles;
5. no module over MAX_LINES lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "pixart_cli"
CORE = {"errors", "io", "geometry", "protocol", "cameras", "models", "solver", "formats", "schemas",
        "__init__", "testing", "progress", "pnp", "heap"}
STAGES = {"capture", "filter", "merge", "job", "solve", "export", "report", "localize", "simulate",
          "track", "plan"}
ORCHESTRATORS = {"nightly"}
UPPER = {"commands", "cli"}
DEPRECATED = {"stages"}   # aliases kept for one release; nothing inside the package may use them
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(path: Path, mods: dict[str, Path]) -> set[str]:
    """pixart_cli modules imported by the file (a ``from M import name`` of a submodule counts it)."""
    tree = ast.parse(path.read_text())
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names if a.name.startswith("pixart_cli"))
            elif isinstance(child, ast.ImportFrom) and child.module and child.module.startswith("pixart_cli"):
                subs = {f"{child.module}.{a.name}" for a in child.names} & set(mods)
                found.update(subs)   # ``from pkg import submodule`` depends on the submodule only
                if len(subs) < len(child.names):
                    found.add(child.module)   # a name defined by the module itself
            visit(child)

    visit(tree)
    return {m for m in found if m in mods}


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {name: _imports(path, mods) for name, path in mods.items()}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _layer(module: str) -> str:
    top = _top(module)
    for name, group in (("core", CORE), ("stage", STAGES), ("orchestrator", ORCHESTRATORS),
                        ("upper", UPPER), ("deprecated", DEPRECATED)):
        if top in group:
            return name
    raise AssertionError(f"{module}: top-level name {top!r} is in no layer of tests/test_layout.py")


def _entry(module: str) -> bool:
    """An entry point or package face of a stage: ``pixart_cli.<stage>`` or ``pixart_cli.<stage>.stage``."""
    parts = module.split(".")
    return len(parts) == 2 or (len(parts) == 3 and parts[2] == "stage")


GRAPH = _graph()


def test_every_module_has_a_layer() -> None:
    for module in GRAPH:
        _layer(module)


def test_the_core_imports_no_stage_or_command() -> None:
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == "core"
           for d in deps if _layer(d) != "core"]
    assert not bad, f"core modules importing upwards: {bad}"


def test_stages_import_no_command_and_no_other_stages_internals() -> None:
    bad = []
    for m, deps in GRAPH.items():
        if _layer(m) not in ("stage", "orchestrator"):
            continue
        for d in deps:
            layer = _layer(d)
            if layer in ("upper", "deprecated"):
                bad.append((m, d))
            elif layer == "orchestrator" and _layer(m) == "stage":
                bad.append((m, d))
            elif layer in ("stage", "orchestrator") and _top(d) != _top(m) and not _entry(d):
                bad.append((m, d))
    assert not bad, (f"imports across stages (internals) or upwards: {bad}; use the other stage's entry "
                     "point pixart_cli.<stage>.stage, or move the shared piece down to a core module")


def test_no_import_circles() -> None:
    # Tarjan's strongly connected components: any component of more than one module is a circle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
            if w == v:
                continue
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            strong(v)
    assert not circles, f"import circles: {circles}"


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_modules_stay_small(module: str) -> None:
    path = _modules()[module]
    n = len(path.read_text().splitlines())
    assert n <= MAX_LINES, f"{path.relative_to(PKG.parent)}: {n} lines > {MAX_LINES}: split it"


def test_the_checks_see_a_violation(tmp_path: Path) -> None:
    """The graph reader is not blind: a function-level upward import is found, a TYPE_CHECKING one is not."""
    f = tmp_path / "m.py"
    f.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pixart_cli.cli\n"
                 "def g():\n    from pixart_cli.commands import common\n")
    mods = _modules()
    assert _imports(f, mods) == {"pixart_cli.commands.common"}
