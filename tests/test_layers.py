"""The project's import structure, read from the source with :mod:`ast` (nothing is imported).

Checked:

- no import cycle among the project's modules (core/, addon/, tools/, benchmarks/, the root
  ``__init__.py``), counting imports inside functions (a lazy import that only hides a cycle is
  still one) and leaving out only ``if TYPE_CHECKING:`` blocks; the add-on is checked on its own.
  Import statements only: a module loaded by name at run time (``importlib``) is not an edge;
- the command line (``core/cli/``) is the top layer: no other module imports it, except
  ``core/__main__.py``, which runs it;
- the core is Blender-independent: nothing in ``core/`` imports ``bpy``, the add-on or the tools, and
  no core code names a path into ``tools/`` or ``addon/``, but for one place (:data:`RUNNER_SITES`):
  the command line, the top layer, names the Blender-side runner it gives validate's renderer;
- inside the core, a module imports only from its own package or from lower ones, in the order of
  :data:`CORE_ORDER`.

A module is named by its path from the repository root (``core/edit/gamut.py`` is ``core.edit.gamut``,
a package by its folder); the root ``__init__.py`` is :data:`ROOT`, the name the extension is loaded
under outside Blender (``tools/validate_blender.py``), so ``perceptual_materials.addon`` is ``addon``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The folders whose modules are the project's (tests/ is not: it imports what it checks).
PROJECT_DIRS = ("core", "addon", "tools", "benchmarks")
#: The name of the root package (the repository root's ``__init__.py``).
ROOT = "perceptual_materials"
#: Folders whose scripts put themselves (and each other) on ``sys.path``: a bare ``import x`` there may be
#: ``tools/x.py`` or ``benchmarks/x.py`` (benchmarks/bench_eevee.py imports tools/validate_blender.py so).
SCRIPT_DIRS = ("tools", "benchmarks")

#: The core's layers, lowest first: a core module imports only from its own package and from lower
#: layers. Packages on one line are peers and do not import each other, except the base modules (the
#: first line), which may. ``core`` itself is the package ``core/__init__.py`` (``__version__``).
CORE_ORDER = (
    ("core", "core.errors", "core.artifact", "core.outputs", "core.limits", "core.forked"),
    ("core.brdf",),
    ("core.upstream",),
    ("core.perception",),
    ("core.space",),
    ("core.bake",),
    ("core.render",),  # the reference renderer, HDRIs, image differences; validate bakes, so above bake
    ("core.edit",),  # edit/principled.py renders a Principled material to start from it, so above render
    ("core.report",),
    ("core.cli",),
    ("core.__main__",),
)
#: Known imports against the order, each with its reason; each is removed when its cause is.
CORE_ORDER_EXCEPTIONS: dict[tuple[str, str], str] = {
    # (importer, imported): why. None now; an entry documents a known edge against the order until it goes.
}


# -------------------------------------------------------------------------------------------------
# Reading the import graph


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts) if parts else ROOT


def project_files() -> dict[str, Path]:
    """Every project module by name: the root ``__init__.py`` and the .py files below :data:`PROJECT_DIRS`."""
    files = {ROOT: REPO / "__init__.py"}
    for folder in PROJECT_DIRS:
        for path in sorted((REPO / folder).rglob("*.py")):
            files[_module_name(path)] = path
    return files


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node of ``tree``, at any depth, except those under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


class Graph:
    """The project's modules and, per module, the project modules it imports, with the line of each import."""

    def __init__(self, files: dict[str, Path]):
        self.files = files
        self.trees = {name: ast.parse(path.read_text(encoding="utf-8"), str(path)) for name, path in files.items()}
        self.edges: dict[str, dict[str, int]] = {}
        self.external: dict[str, dict[str, int]] = {}  # top-level names of non-project imports
        for name, tree in self.trees.items():
            self.edges[name], self.external[name] = {}, {}
            for node in _imports(tree):
                for target in self._targets(name, node):
                    resolved = self._resolve(name, target)
                    if resolved is None:
                        self.external[name].setdefault(target.split(".")[0], node.lineno)
                    elif resolved != name:
                        self.edges[name].setdefault(resolved, node.lineno)

    def _package(self, name: str) -> list[str]:
        """The package a module's relative imports start from (the root's is the empty path)."""
        parts = [] if name == ROOT else name.split(".")
        is_package = name == ROOT or self.files[name].name == "__init__.py"
        return parts if is_package else parts[:-1]

    def _targets(self, name: str, node) -> list[str]:
        """Absolute dotted names ``node`` imports (for ``from X import a``: ``X.a`` and ``X``)."""
        if isinstance(node, ast.Import):
            return [alias.name for alias in node.names]
        if node.level:
            base = self._package(name)
            if node.level > 1:
                base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
            if not prefix:  # from <root> import x
                return [alias.name for alias in node.names]
        else:
            prefix = node.module
        # ``from X import a``: ``a`` is a submodule when one exists, else a name defined in X.
        return [f"{prefix}.{alias.name}" if self._resolve(name, f"{prefix}.{alias.name}") else prefix
                for alias in node.names]

    def _resolve(self, importer: str, dotted: str) -> str | None:
        """The project module ``dotted`` names, or None for anything else (stdlib, numpy, bpy)."""
        if dotted.startswith(ROOT + ".") or dotted == ROOT:
            dotted = dotted[len(ROOT) + 1:] or ROOT
        if dotted in self.files:
            return dotted
        head = dotted.split(".")[0]
        if importer.split(".")[0] in SCRIPT_DIRS:
            for folder in SCRIPT_DIRS:
                if f"{folder}.{dotted}" in self.files and head not in self.files:
                    return f"{folder}.{dotted}"
        return None

    def knots(self, within=None) -> list[tuple[list[str], list[str]]]:
        """The import cycles as ``(cycle, knot)`` pairs, one per knot: a strongly connected component (of
        the graph restricted to the modules ``within`` accepts; Tarjan's algorithm), that is, modules that all
        import each other directly or not, and a shortest cycle through its first module (the first module
        repeated at the end)."""
        keep = [n for n in self.edges if within is None or within(n)]
        kept = set(keep)
        index, low, on_stack, stack, components = {}, {}, set(), [], []

        def visit(v):
            # Iterative: a recursive walk of a few hundred modules would be fine, but iteration has no limit.
            work = [(v, iter(sorted(w for w in self.edges[v] if w in kept)))]
            index[v] = low[v] = len(index)
            stack.append(v)
            on_stack.add(v)
            while work:
                node, children = work[-1]
                for w in children:
                    if w not in index:
                        index[w] = low[w] = len(index)
                        stack.append(w)
                        on_stack.add(w)
                        work.append((w, iter(sorted(x for x in self.edges[w] if x in kept))))
                        break
                    if w in on_stack:
                        low[node] = min(low[node], index[w])
                else:
                    work.pop()
                    if work:
                        low[work[-1][0]] = min(low[work[-1][0]], low[node])
                    if low[node] == index[node]:
                        component = []
                        while True:
                            w = stack.pop()
                            on_stack.discard(w)
                            component.append(w)
                            if w == node:
                                break
                        if len(component) > 1:
                            components.append(sorted(component))

        for v in sorted(keep):
            if v not in index:
                visit(v)
        return [(self._one_cycle(c), c) for c in components]

    def _one_cycle(self, component: list[str]) -> list[str]:
        """A shortest cycle through the first module of a strongly connected ``component``, for the message."""
        members, start = set(component), component[0]
        previous, frontier = {start: None}, [start]
        while frontier:
            nxt = []
            for v in frontier:
                for w in sorted(self.edges[v]):
                    if w == start:
                        path = [v]
                        while previous[path[-1]] is not None:
                            path.append(previous[path[-1]])
                        return [*reversed(path), start]
                    if w in members and w not in previous:
                        previous[w] = v
                        nxt.append(w)
            frontier = nxt
        return component

    def describe(self, cycle: list[str]) -> str:
        """``a (a.py:12) -> b (b.py:40) -> a``: each import with the file and line that makes it."""
        steps = [f"{a} ({self.files[a].relative_to(REPO)}:{self.edges[a][b]})" for a, b in zip(cycle, cycle[1:])]
        return " -> ".join([*steps, cycle[-1]])


@pytest.fixture(scope="module")
def graph() -> Graph:
    return Graph(project_files())


def _in(prefix: str):
    return lambda name: name == prefix or name.startswith(prefix + ".")


def _cycle_report(graph: Graph, knots) -> str:
    """Each cycle with the file and line of every import in it, and the modules of its knot."""
    return "import cycles:\n" + "\n".join(f"  {graph.describe(cycle)}\n    (knot: {', '.join(knot)})"
                                          for cycle, knot in knots)


# -------------------------------------------------------------------------------------------------
# The checks


def test_the_graph_sees_the_imports_it_must(graph):
    """The reader resolves what the checks rely on: relative, lazy, ``from . import`` and root-package imports."""
    assert "core.cli" in graph.edges["core.__main__"]  # from .cli import main
    assert "core.render.hdri" in graph.edges["core.render.validate.quadrature"]  # from .. import hdri
    assert "core.bake.lobes" in graph.edges["core.render.validate.quadrature"]  # from ...bake.lobes import ...
    assert "core.bake.lut" in graph.edges["core.render.validate.sweep"]  # inside validate()
    assert "core.render.validate.sweep" in graph.edges["core.render.validate"]  # from .sweep import ...
    assert "core" in graph.edges["core.report.demo"]  # from .. import __version__
    assert "addon" in graph.edges[ROOT]  # from . import addon, inside register()
    assert any(_in("core")(t) for name in filter(_in("addon"), graph.edges) for t in graph.edges[name])  # ..core
    assert "tools.validate_blender" in graph.edges["benchmarks.bench_eevee"]  # a bare import via sys.path
    assert "bpy" in graph.external["addon"] and "numpy" in graph.external["core.bake.lobes"]


def test_no_import_cycle_outside_the_addon(graph):
    knots = graph.knots(within=lambda name: not _in("addon")(name))
    assert not knots, _cycle_report(graph, knots)


def test_no_import_cycle_in_the_addon(graph):
    knots = graph.knots(within=_in("addon"))
    assert not knots, _cycle_report(graph, knots)


def test_no_import_cycle_through_the_addon_and_the_rest(graph):
    """The whole project at once: a cycle that leaves the add-on (to the core, the tools, the root) is caught
    here even where neither part has one alone; the add-on's own cycles are the test above's."""
    mixed = [(cycle, knot) for cycle, knot in graph.knots() if not all(map(_in("addon"), knot))]
    assert not mixed, _cycle_report(graph, mixed)


def test_only_the_entry_point_imports_the_command_line(graph):
    allowed = _in("core.cli")
    wrong = [f"{name} ({graph.files[name].relative_to(REPO)}:{graph.edges[name][t]}) imports {t}"
             for name in graph.edges if not allowed(name) and name != "core.__main__"
             for t in graph.edges[name] if allowed(t)]
    assert not wrong, "the command line is the top layer; nothing else imports it:\n" + "\n".join(wrong)


def test_the_core_imports_no_blender_addon_or_tools(graph):
    wrong = []
    for name in filter(_in("core"), graph.edges):
        where = graph.files[name].relative_to(REPO)
        wrong += [f"{where}:{line} imports {t}" for t, line in graph.edges[name].items() if not _in("core")(t)]
        wrong += [f"{where}:{line} imports {t}" for t, line in graph.external[name].items() if t in ("bpy", "mathutils")]
    assert not wrong, "\n".join(wrong)


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def upward_paths(tree: ast.AST) -> list[tuple[int, str]]:
    """Strings in code (docstrings left out) that are paths into tools/ or addon/: a path component
    ``"tools"`` / ``"addon"`` (``root / "tools" / ...``) or a relative path starting with one."""
    skip = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            text = node.value.replace("\\", "/")
            if text in ("tools", "addon") or text.startswith(("tools/", "addon/", "./tools/", "./addon/")):
                found.append((node.lineno, node.value))
    return found


#: The one place the core names the Blender side: the command line, the top layer, gives validate its
#: runner (``tools/validate_blender.py``, run with the bpy wheel's Python); the renderer itself is given it.
RUNNER_SITES = {("core.cli.validate", "tools")}


def test_no_core_module_reaches_into_tools_or_addon_by_path(graph):
    wrong = [f"{graph.files[name].relative_to(REPO)}:{line}: {text!r}"
             for name in filter(_in("core"), graph.trees)
             for line, text in upward_paths(graph.trees[name]) if (name, text) not in RUNNER_SITES]
    assert not wrong, "core code names a tools/ or addon/ path:\n" + "\n".join(wrong)
    used = {(name, text) for name, text in RUNNER_SITES for _, t in upward_paths(graph.trees[name]) if t == text}
    assert used == RUNNER_SITES, f"remove from RUNNER_SITES: {RUNNER_SITES - used}"


def _layer(name: str) -> tuple[int, str] | None:
    """(rank, package) of a core module in :data:`CORE_ORDER`; the package is the longest entry it is in."""
    best = None
    for rank, entries in enumerate(CORE_ORDER):
        for entry in entries:
            if _in(entry)(name) and (best is None or len(entry) > len(best[1])):
                best = (rank, entry)
    return best


def test_every_core_module_has_a_layer(graph):
    missing = [name for name in graph.edges if _in("core")(name) and _layer(name) is None]
    assert not missing, f"add these to CORE_ORDER: {missing}"


def test_core_modules_import_only_their_own_package_or_lower_layers(graph):
    wrong = []
    for name in filter(_in("core"), graph.edges):
        rank, package = _layer(name)
        for target, line in graph.edges[name].items():
            if not _in("core")(target) or (name, target) in CORE_ORDER_EXCEPTIONS:
                continue
            t_rank, t_package = _layer(target)
            same = package == t_package and package != "core"  # the base modules are a layer, not a package
            if not (same or t_rank < rank or (rank == 0 and t_rank == 0)):
                wrong.append(f"{graph.files[name].relative_to(REPO)}:{line}: {name} ({package}) imports "
                             f"{target} ({t_package}), which is not below it")
    assert not wrong, "imports against CORE_ORDER:\n" + "\n".join(wrong)


def test_the_order_exceptions_are_still_needed(graph):
    """An exception whose import is gone is removed from :data:`CORE_ORDER_EXCEPTIONS`, so none outlives its cause."""
    stale = [pair for pair in CORE_ORDER_EXCEPTIONS if pair[1] not in graph.edges.get(pair[0], {})]
    assert not stale, f"remove from CORE_ORDER_EXCEPTIONS: {stale}"


if __name__ == "__main__":  # a quick look at the graph: python tests/test_layers.py
    g = Graph(project_files())
    print(_cycle_report(g, g.knots()))
    sys.exit(0)
