"""Style rules that a linter does not check: short functions and modules, no import circle."""

import ast
from pathlib import Path

MAX_LINES = 80
"""Longest function allowed, in source lines from ``def`` to its last line."""

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ROOT / "baselines"
PACKAGES = [ROOT / "formation_env", BASELINES, ROOT / "agents"]


def _long_functions(root: Path, limit: int) -> list[str]:
    """``path:line name (n lines)`` for every function over ``limit`` lines.

    Args:
        root: folder searched recursively for ``*.py`` files.
        limit: largest allowed length in lines.

    Returns:
        One entry per offending function (nested functions and methods included).
    """
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            n = node.end_lineno - node.lineno + 1
            if n > limit:
                rel = path.relative_to(root.parent)
                found.append(f"{rel}:{node.lineno} {node.name} ({n} lines)")
    return found


def test_baselines_has_python_files():
    # Guards the test below against passing vacuously on a moved folder.
    assert any(BASELINES.rglob("*.py"))


def test_no_function_over_80_lines():
    long = [entry for pkg in PACKAGES for entry in _long_functions(pkg, MAX_LINES)]
    assert not long, "split these functions:\n" + "\n".join(long)


def test_detects_a_long_function(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (pkg / "m.py").write_text(f"def short():\n    pass\n\n\ndef big():\n{body}\n")
    assert _long_functions(pkg, MAX_LINES) == ["pkg/m.py:5 big (81 lines)"]


MAX_MODULE_LINES = 600
"""Longest module allowed, in lines, outside ``baselines/paper`` (the paper's analysis
reads as one derivation per module)."""


def _long_modules(root: Path, limit: int) -> list[str]:
    """``path (n lines)`` for every module under ``root`` over ``limit`` lines."""
    found = []
    for path in sorted(root.rglob("*.py")):
        if BASELINES / "paper" in path.parents:
            continue
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            found.append(f"{path.relative_to(root.parent)} ({n} lines)")
    return found


def test_no_module_over_600_lines():
    long = [entry for pkg in PACKAGES for entry in _long_modules(pkg, MAX_MODULE_LINES)]
    assert not long, "split these modules:\n" + "\n".join(long)


def _module_name(path: Path, top: Path) -> str:
    parts = list(path.relative_to(top).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _runtime_imports(
    tree: ast.Module, module: str, is_package: bool
) -> set[tuple[str, str | None]]:
    """``(module, name)`` of each import statement (``name`` None for ``import m``).

    Every import statement counts, at module level or inside a function (a deferred
    import still ties the two modules together), except those of ``if TYPE_CHECKING:``
    blocks, which never run.
    """
    found: set[tuple[str, str | None]] = set()
    package = module if is_package else module.rpartition(".")[0]

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.Import):
                found.update((alias.name, None) for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                found.update((base, alias.name) for alias in node.names)
            elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                visit(node.orelse)
            else:
                for field in ("body", "orelse", "finalbody", "handlers", "cases"):
                    for child in getattr(node, field, ()):
                        visit([child] if isinstance(child, ast.stmt) else child.body)

    visit(tree.body)
    return found


def _import_graph(roots: list[Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports at import time."""
    sources = {}
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            sources[_module_name(path, root.parent)] = path
    graph = {}
    for name, path in sources.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[name] = set()
        for base, attr in _runtime_imports(tree, name, path.name == "__init__.py"):
            # ``from pkg import sub`` needs the submodule; ``pkg`` itself only when
            # the name is one of its attributes.
            target = f"{base}.{attr}" if f"{base}.{attr}" in sources else base
            if target in sources and target != name:
                graph[name].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def strongconnect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return found


def test_no_runtime_import_circle():
    cycles = _cycles(_import_graph(PACKAGES))
    assert not cycles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_detects_an_import_circle(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg import b\n")
    (pkg / "b.py").write_text("from . import c\n")
    (pkg / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import d\n"
        "import pkg.a\n"
    )
    (pkg / "d.py").write_text("def f():\n    from pkg import e\n")
    (pkg / "e.py").write_text("class E:\n    def g(self):\n        import pkg.d\n")
    # A package that imports a submodule which imports a sibling through the
    # package is no circle; a submodule that takes a name of the package is.
    sub = pkg / "sub"
    sub.mkdir()
    (sub / "__init__.py").write_text("from pkg.sub.x import X\nfrom . import z\n")
    (sub / "x.py").write_text("from pkg.sub import y\nX = 1\n")
    (sub / "y.py").write_text("")
    (sub / "z.py").write_text("from pkg.sub import X\n")
    (pkg / "w.py").write_text("from pkg.sub import z\n")
    assert _cycles(_import_graph([pkg])) == [
        ["pkg.a", "pkg.b", "pkg.c"],
        ["pkg.d", "pkg.e"],
        ["pkg.sub", "pkg.sub.z"],
    ]


def test_detects_a_long_module(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "m.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    assert _long_modules(pkg, MAX_MODULE_LINES) == [
        f"pkg/m.py ({MAX_MODULE_LINES + 1} lines)"
    ]
