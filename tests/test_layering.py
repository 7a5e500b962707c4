"""The house rules, read from the sources (ast), not from what happens to be imported.

1. Nothing under ``rig/`` imports ``cosim`` except the composition root, ``rig/cli/``: a user
   with a real drive deletes ``cosim/`` and the controller side still imports and runs.
2. No import circle between the project's modules, counting every import: top-level, inside
   functions, and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rig", "cosim")
COMPOSITION_ROOT = "rig.cli"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports_of(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules ``path`` (module ``name``) imports, anywhere in the file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:  # `from pkg import module` imports the module
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    return {m for m in found if m in known and m != name}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: imports_of(path, name, set(modules)) for name, path in modules.items()}


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_the_controller_side_never_imports_the_simulated_plant(graph: dict[str, set[str]]
                                                               ) -> None:
    breaches = sorted(f"{m} imports {dep}" for m, deps in graph.items()
                      if _inside(m, "rig") and not _inside(m, COMPOSITION_ROOT)
                      for dep in deps if _inside(dep, "cosim"))
    assert breaches == []


def test_there_is_no_import_circle(graph: dict[str, set[str]]) -> None:
    circles = strongly_connected(graph)
    assert [sorted(c) for c in circles if len(c) > 1] == []


def test_the_checks_see_a_breach_and_a_circle() -> None:
    # the two rules on a made-up graph, so a walker that finds nothing cannot pass silently
    bad = {"rig.a": {"cosim.b"}, "cosim.b": {"rig.c"}, "rig.c": {"cosim.b"}}
    assert [sorted(c) for c in strongly_connected(bad) if len(c) > 1] == [["cosim.b", "rig.c"]]
    real = project_modules()
    assert "rig.cli.main" in real and "cosim.virtual.episode" in real
    assert "cosim.virtual.episode" in imports_of(real["rig.cli.simulate"], "rig.cli.simulate",
                                                 set(real))


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components of ``graph`` (iterative: no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[set[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                out.append(component)
    return out
