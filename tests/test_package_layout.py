"""The tree reads as it is drawn: the method's modules never import the toy world, the pictures/widgets or the
applications (not even lazily inside a function); no two modules of the package import each other in a circle;
no function is longer than a reader can hold (80 lines); every subpackage says what it holds.

Imports are read from the source (:mod:`ast`), every ``import`` / ``from ... import`` anywhere in a file,
lazy ones inside functions included, relative ones resolved to absolute module names.
"""
import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "artdeco_lite"
FORBIDDEN = ("artdeco_lite.toy", "artdeco_lite.ui", "artdeco_lite.apps")
METHOD = sorted(p for p in PKG.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
NEUTRAL = sorted([*PKG.glob("fast/*.py"), *PKG.glob("adapters/*.py")])  # fast paths and real-prior adapters
ALL = sorted(PKG.rglob("*.py"))
SUBPACKAGES = sorted(p.parent for p in PKG.glob("*/__init__.py"))
MAX_FUNCTION_LINES = 80  # the bound: a function a reader can follow on one screen and a half


def module_name(path: Path) -> str:
    """``artdeco_lite/toy/judge.py`` -> ``artdeco_lite.toy.judge``; a package's ``__init__.py`` -> the package."""
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in ALL}


def _import_nodes(path: Path):
    """(absolute base module, [imported names]) of every import statement in ``path``, lazy ones included."""
    package = ".".join(path.relative_to(PKG.parent).with_suffix("").parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod, [a.name for a in node.names]


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports anywhere in its body, as absolute dotted names (with ``from m import x``
    also ``m.x``, which may be a submodule or just a name)."""
    found = set()
    for mod, names in _import_nodes(path):
        found.add(mod)
        found.update(f"{mod}.{n}" for n in names)
    return found


def _package_module(dotted: str) -> str | None:
    """The longest prefix of ``dotted`` that is a module of the package (``a.b.Name`` -> ``a.b``), or None."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in MODULES:
            return ".".join(parts[:i])
    return None


def import_graph() -> dict[str, set[str]]:
    """{module: the package modules it imports}. ``from m import x`` points at the submodule ``m.x`` where there
    is one, else at ``m``; the parent packages Python runs on the way are not edges (their ``__init__`` files hold
    only docstrings: :func:`test_subpackages_say_what_they_hold`)."""
    graph = {}
    for name, path in MODULES.items():
        edges = set()
        for mod, names in _import_nodes(path):
            targets = [f"{mod}.{n}" if f"{mod}.{n}" in MODULES else mod for n in names] or [mod]
            edges.update(t for t in map(_package_module, targets) if t is not None and t != name)
        graph[name] = edges
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One import cycle ``[a, b, ..., a]`` per strongly connected component of more than one module (Tarjan's
    algorithm, then the shortest way round from the component's first module)."""
    index, low, stack, on_stack, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_shortest_cycle(graph, comp) for comp in comps)


def _shortest_cycle(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """The shortest way from the first module of a strongly connected component back to itself (breadth first)."""
    start = min(comp)
    paths, frontier = {start: [start]}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"not a cycle: {sorted(comp)}")


def function_lengths(path: Path):
    """(qualified name, first line, lines) of every function and method in ``path`` (the ``def`` line to the last
    line of its body, docstring included, decorators not)."""
    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                yield name, child.lineno, child.end_lineno - child.lineno + 1
                yield from walk(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
            else:
                yield from walk(child, prefix)

    yield from walk(ast.parse(path.read_text()), "")


# --------------------------------------------------------------------------- the layout
@pytest.mark.parametrize("path", METHOD + NEUTRAL, ids=lambda p: str(p.relative_to(PKG)))
def test_method_modules_never_import_stand_ins(path):
    bad = sorted(m for m in imported_modules(path) if m.startswith(FORBIDDEN))
    assert not bad, f"{path.relative_to(PKG)} imports {bad}: the method must not depend on toy/ui/apps"


def test_the_checker_sees_relative_and_lazy_imports():
    graph = import_graph()
    assert "artdeco_lite.ui.viz" in graph["artdeco_lite.ui.fieldviz"]  # relative
    assert "artdeco_lite.apps.train_command" in graph["artdeco_lite.apps.cli"]  # lazy, inside cmd_train
    assert "artdeco_lite.toy.judge" in graph["artdeco_lite.toy.evaluation"]  # `from .judge import ...`
    assert "artdeco_lite.apps.args" in graph["artdeco_lite.apps.train_command"]
    assert any(m.startswith("artdeco_lite.toy") for m in imported_modules(PKG / "apps" / "demo.py"))
    assert all(m in MODULES for edges in graph.values() for m in edges)


def test_the_cycle_finder_finds_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []
    two = find_cycles({"a": {"b"}, "b": {"a"}, "x": {"y"}, "y": {"z", "x"}, "z": set()})
    assert two == [["a", "b", "a"], ["x", "y", "x"]]


def test_no_import_cycle_in_the_package():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles (lazy imports included):\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_function_longer_than_80_lines():
    long = [f"{path.relative_to(PKG.parent)}:{line} {name} ({n} lines)"
            for path in ALL for name, line, n in function_lengths(path) if n > MAX_FUNCTION_LINES]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them):\n" + "\n".join(long)


def test_the_length_checker_counts_methods_and_nested_functions(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("class A:\n    def f(self):\n        def g():\n            pass\n        return g\n\n"
                   "@staticmethod\ndef h():\n    '''doc'''\n")
    assert sorted(function_lengths(src)) == [("A.f", 2, 4), ("A.f.g", 3, 2), ("h", 8, 2)]


@pytest.mark.parametrize("sub", SUBPACKAGES, ids=lambda p: p.name)
def test_subpackages_say_what_they_hold(sub):
    """Each subpackage's ``__init__`` is its docstring and nothing else (importing ``artdeco_lite.toy.judge`` runs
    no other module, and the import graph above has no hidden edges), and every module in it has a docstring."""
    init = ast.parse((sub / "__init__.py").read_text())
    doc = ast.get_docstring(init)
    assert doc and len(doc.split()) >= 8, f"{sub.name}/__init__.py: say in a sentence what the subpackage holds"
    code = [type(n).__name__ for n in init.body[1:]]
    assert not code, f"{sub.name}/__init__.py holds code ({code}); keep it to the docstring"
    undocumented = [p.name for p in sorted(sub.glob("*.py")) if not ast.get_docstring(ast.parse(p.read_text()))]
    assert not undocumented, f"modules of {sub.name}/ without a docstring: {undocumented}"
