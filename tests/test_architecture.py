"""The package structure: no import cycle among the project's modules (imports inside functions
included; an ``if TYPE_CHECKING:`` block is for annotations only and never runs) and no private
name imported from another module."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dlsm", "reference_fem", "verification", "benchmarks")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            mods[name[: -len(".__init__")] if name.endswith(".__init__") else name] = f
    return mods


def _imports(mods: dict[str, Path]):
    """(importer, imported module, imported name or None, line) for every import of a
    project module, at any depth of the file."""
    for m, f in mods.items():
        tree = ast.parse(f.read_text(), filename=str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
                node.body = [ast.Pass()]  # annotations only: not imported at run time
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    if full in mods:  # "from package import module"
                        yield m, full, None, node.lineno
                    elif node.module in mods:
                        yield m, node.module, a.name, node.lineno
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods:
                        yield m, a.name, None, node.lineno


def test_no_import_cycle():
    mods = _modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, target, _, _ in _imports(mods):
        if target != m:
            edges[m].add(target)
    # depth-first search with colours: grey = on the current path
    colour = dict.fromkeys(mods, 0)
    cycles = []

    def visit(v, path):
        colour[v] = 1
        for w in sorted(edges[v]):
            if colour[w] == 1:
                cycles.append(" -> ".join(path[path.index(w):] + [w]))
            elif colour[w] == 0:
                visit(w, path + [w])
        colour[v] = 2

    for v in sorted(mods):
        if colour[v] == 0:
            visit(v, [v])
    assert not cycles, "import cycles: " + "; ".join(cycles)


def test_no_private_name_imported_across_modules():
    mods = _modules()
    bad = [f"{m}:{line} imports {name} from {target}" for m, target, name, line in _imports(mods)
           if name is not None and name.startswith("_") and target != m]
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_cycle_and_a_private_import(tmp_path, monkeypatch):
    """The two checks above can fail: on a two-module package that has both faults."""
    pkg = tmp_path / "dlsm"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from dlsm.b import _g\n")
    (pkg / "b.py").write_text("from dlsm.a import f\n\ndef _g():\n    pass\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    monkeypatch.setattr(__import__(__name__), "PACKAGES", ("dlsm",))
    import pytest

    with pytest.raises(AssertionError, match="dlsm.a -> dlsm.b -> dlsm.a"):
        test_no_import_cycle()
    with pytest.raises(AssertionError, match="imports _g from dlsm.b"):
        test_no_private_name_imported_across_modules()
