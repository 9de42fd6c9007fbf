"""The import rules of DESIGN.md, read from the source (ast): no cycle, no private import.

Every import counts, also those inside functions (they hide a cycle from the
interpreter, not from this test). A module may not take another module's
underscore name (``from .x import _y``, ``x._y``); it may use its own.
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cellase"


def _modules(root: Path) -> dict[str, Path]:
    """Dotted module name → file, for every .py file of the package at ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` names (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if path.name != "__init__.py":
        base = base[:-1]  # a module's package
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(root: Path) -> tuple[dict[str, set[str]], list[str]]:
    """Edges between the package's modules, and the private imports found.

    ``from pkg import name`` where ``pkg.name`` is a module counts as an import
    of that module; ``import a.b`` and ``from a import b`` as one of ``a.b``.
    """
    mods = _modules(root)
    edges: dict[str, set[str]] = {m: set() for m in mods}
    private: list[str] = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        aliases: dict[str, str] = {}  # local name → module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods:
                        edges[mod].add(a.name)
                        aliases[a.asname or a.name] = a.name
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(mod, path, node)
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    if sub in mods:
                        edges[mod].add(sub)
                        aliases[a.asname or a.name] = sub
                    elif target in mods:
                        edges[mod].add(target)
                        aliases[a.asname or a.name] = f"{target}.{a.name}"
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            private.append(f"{mod} imports {target}.{a.name}")
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and aliases[node.value.id].rsplit(".", 1)[0] != mod
                and aliases[node.value.id] != mod
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                private.append(f"{mod} uses {aliases[node.value.id]}.{node.attr}")
        edges[mod].discard(mod)
    return edges, private


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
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
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_cellase_has_no_import_cycle():
    edges, _ = import_graph(PACKAGE)
    assert len(edges) > 40  # the whole package was read
    assert cycles(edges) == []


def test_no_module_imports_another_modules_private_names():
    _, private = import_graph(PACKAGE)
    assert private == []


def test_modules_stay_readable():
    """No module over ~800 lines unless its docstring says it is one algorithm read whole."""
    long = []
    for mod, path in _modules(PACKAGE).items():
        text = path.read_text(encoding="utf-8")
        if text.count("\n") > 850 and "reads best whole" not in text[:6000]:
            long.append(f"{mod}: {text.count(chr(10))} lines")
    assert long == []


def _plant(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "planted"
    for name, body in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(body))
    return root


@pytest.mark.parametrize(
    "files, expected",
    [
        (  # a loop through a function-level import and a subpackage
            {
                "__init__.py": "",
                "a.py": "from .sub import b\n",
                "sub/__init__.py": "",
                "sub/b.py": "def f():\n    from ..c import g\n",
                "c.py": "import planted.a\n",
            },
            [["planted.a", "planted.c", "planted.sub.b"]],
        ),
        ({"__init__.py": "", "a.py": "from . import b\n", "b.py": "X = 1\n"}, []),
    ],
)
def test_cycle_detection_can_fail(tmp_path, files, expected):
    edges, _ = import_graph(_plant(tmp_path, files))
    assert cycles(edges) == expected


def test_private_import_detection_can_fail(tmp_path):
    root = _plant(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "def _helper():\n    pass\n\ndef own():\n    return _helper()\n",
            "b.py": "from .a import _helper\n",
            "c.py": "from . import a\n\ndef f():\n    return a._helper()\n",
            "d.py": "from .a import own\n",
            "e.py": "class K:\n    def _m(self):\n        pass\n",
            "f.py": "from .e import K\n\nK._m(None)\n",
        },
    )
    _, private = import_graph(root)
    assert private == [
        "planted.b imports planted.a._helper",
        "planted.c uses planted.a._helper",
        "planted.f uses planted.e.K._m",
    ]
