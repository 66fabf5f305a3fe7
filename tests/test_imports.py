"""The package's modules import one another without a cycle (issue 20 item 14: ``studies.seed`` and
``studies.seed_report`` imported each other, one of the two imports hidden in a function).

The import graph is read from the source with ``ast``: every ``import`` statement counts, also those inside
functions (a lazy import still ties the two modules together and breaks as soon as it moves to the top)."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hyq_cosim"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of the package it imports (``from a.b import c`` imports a.b, and a.b.c if
    that is a module)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        imported = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                imported.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module)
                imported.update(f"{node.module}.{alias.name}" for alias in node.names)
        graph[name] = {m for m in imported if m in files and m != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (the first repeated at the end), or None."""
    state = {}          # absent: not visited, 1: on the current path, 2: done

    def visit(module, path):
        state[module] = 1
        path.append(module)
        for dep in sorted(graph[module]):
            if state.get(dep) == 1:
                return path[path.index(dep):] + [dep]
            if dep not in state:
                cycle = visit(dep, path)
                if cycle:
                    return cycle
        path.pop()
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state:
            cycle = visit(module, [])
            if cycle:
                return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    """The check below could pass by never finding anything: a known cycle must be found."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_module_of_the_package_imports_itself_through_others():
    """Catches seed <-> seed_report (and any new cycle), lazy imports included."""
    graph = import_graph()
    assert "hyq_cosim.studies.seed_report" in graph["hyq_cosim.studies.seed"]   # the graph sees real imports
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("module", ["hyq_cosim.studies.seed", "hyq_cosim.studies.seed_report",
                                    "hyq_cosim.studies.seed_plan"])
def test_each_study_module_imports_alone_in_a_fresh_interpreter(module):
    """A module that only works once its partner is loaded first fails here; the report module must not
    need the study runner at all."""
    code = (f"import sys, {module}\n"
            f"assert {module!r} in sys.modules\n"
            f"if {module!r} != 'hyq_cosim.studies.seed':\n"
            f"    assert 'hyq_cosim.studies.seed' not in sys.modules, 'loads the study runner'\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=PACKAGE.parent, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("heavy", ["matplotlib", "rerun"])
def test_importing_the_package_does_not_load_matplotlib_or_rerun(heavy):
    """``import hyq_cosim`` (every command's and every pool worker's start) leaves matplotlib and rerun
    unloaded: each costs ~0.3-0.9 s per interpreter and only the figure and recording writers need them
    (rerun is an optional extra). Catches a module-level figure or recording import creeping back into a
    module the package imports (trials.trial had one)."""
    code = f"import sys, hyq_cosim; print(sorted(m for m in sys.modules if m.split('.')[0] == {heavy!r}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", out
