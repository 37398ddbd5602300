"""The import graph follows the layer table (README, "Architecture").

Every ``import`` of a testbed module is walked, those inside functions included: a package
may import from its own layer's row and the rows below it, never from a row above, and
no two packages may import each other. A lazy import (inside a function) is allowed only
where it keeps a heavy library out of a light command, and then it says why in a
``# lazy: ...`` comment above it (or above the run of imports it opens).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The layer table, lowest first: a package may import from its own row and those below.
#: ``<root>`` is ``testbed/__init__.py`` (the version).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("<root>", "datatypes", "errors", "fileio", "registry", "strict_yaml"),
    ("scenario",),
    ("sim",),
    ("drivers",),
    ("sensors",),
    ("logs",),
    ("predict",),
    ("control",),
    ("metrics",),
    ("reports",),
    ("loop",),
    ("battery",),
    ("experiments",),
    ("envs",),
    ("bench",),
    ("cli",),
)
RANK = {pkg: i for i, row in enumerate(LAYERS) for pkg in row}


@dataclass(frozen=True, slots=True)
class Import:
    """One import of a testbed module: who, what, where, and whether inside a function."""
    module: str
    target: str
    path: Path
    line: int
    lazy: bool
    reason: str


def module_name(path: Path, root: Path = ROOT) -> str:
    """``testbed.loop.stepper`` for testbed/loop/stepper.py (envs/ is testbed.envs)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[0] == "envs":
        parts = ["testbed", "envs", *parts[1:]]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_of(module: str) -> str:
    """The layer-table package of a testbed module (``loop`` for testbed.loop.stepper)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "<root>"


def imports_of(path: Path, root: Path = ROOT) -> list[Import]:
    """Every import of a testbed module in the file, at any depth."""
    mod = module_name(path, root)
    is_pkg = path.name == "__init__.py"
    lines = path.read_text().splitlines()
    out: list[Import] = []

    def reason(lineno: int) -> str:
        """The ``# lazy:`` comment (its first line) above the run of imports that holds
        line ``lineno``."""
        i = lineno - 2
        while i >= 0:
            text = lines[i].strip()
            if text.startswith("# lazy:"):
                return text[len("# lazy:"):].strip()
            if not (text.startswith(("from ", "import ", ")", "#")) or text.endswith(",")
                    or not text):
                return ""
            i -= 1
        return ""

    def walk(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                out.extend(Import(mod, a.name, path, child.lineno, lazy, reason(child.lineno))
                           for a in child.names if a.name.split(".")[0] == "testbed")
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - (child.level - 1)]
                    target = ".".join([*base, *([child.module] if child.module else [])])
                else:
                    target = child.module or ""
                if target.split(".")[0] == "testbed":
                    out.append(Import(mod, target, path, child.lineno, lazy,
                                      reason(child.lineno)))
            walk(child, inner)

    walk(ast.parse(path.read_text()), False)
    return out


def all_imports(root: Path = ROOT) -> list[Import]:
    files = sorted((root / "testbed").rglob("*.py")) + sorted((root / "envs").rglob("*.py"))
    return [imp for f in files for imp in imports_of(f, root)]


def upward(imports: list[Import], root: Path = ROOT) -> list[str]:
    """The imports that run up the layer table (or name a package the table lacks)."""
    bad = []
    for imp in imports:
        src, dst = package_of(imp.module), package_of(imp.target)
        if src == dst:
            continue
        where = f"{imp.path.relative_to(root)}:{imp.line}"
        if src not in RANK or dst not in RANK:
            bad.append(f"{where}: {src} or {dst} is not in the layer table")
        elif RANK[dst] > RANK[src]:
            bad.append(f"{where}: {src} imports {imp.target} ({dst} is a layer above {src})")
    return bad


def package_cycles(imports: list[Import]) -> list[str]:
    """Pairs of packages that import each other (directly)."""
    edges: dict[str, set[str]] = defaultdict(set)
    for imp in imports:
        src, dst = package_of(imp.module), package_of(imp.target)
        if src != dst:
            edges[src].add(dst)
    return sorted(f"{a} <-> {b}" for a, dsts in edges.items() for b in dsts
                  if a < b and a in edges.get(b, ()))


def module_cycles(imports: list[Import]) -> list[list[str]]:
    """Groups of modules that import each other, at any depth (strongly connected)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for imp in imports:
        graph[imp.module].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(groups)


def test_every_package_is_in_the_table() -> None:
    found = {p.name for p in (ROOT / "testbed").iterdir()
             if (p / "__init__.py").is_file()} | {"envs"}
    found |= {p.stem for p in (ROOT / "testbed").glob("*.py") if p.stem != "__init__"}
    assert sorted(found - set(RANK)) == []


def test_no_import_runs_up_the_layer_table() -> None:
    assert upward(all_imports()) == []


def test_no_two_packages_import_each_other() -> None:
    assert package_cycles(all_imports()) == []


def test_lazy_imports_say_why() -> None:
    silent = [f"{i.path.relative_to(ROOT)}:{i.line}: {i.target}" for i in all_imports()
              if i.lazy and not i.reason]
    assert silent == []


def test_a_planted_upward_import_is_caught(tmp_path: Path) -> None:
    """The check fails on an upward import, at module level or hidden in a function, and
    a lazy import without its reason is reported."""
    pkg = tmp_path / "testbed" / "sim"
    pkg.mkdir(parents=True)
    for body, lazy in (("from testbed.loop.stepper import Stepper\n", False),
                       ("def f() -> None:\n    import testbed.battery.runner\n", True)):
        (pkg / "planted.py").write_text(body)
        found = imports_of(pkg / "planted.py", tmp_path)
        bad = upward(found, tmp_path)
        assert len(bad) == 1
        assert bad[0].startswith("testbed/sim/planted.py:")
        assert "a layer above sim" in bad[0]
        assert [i.lazy and not i.reason for i in found] == [lazy]


def test_a_planted_cycle_is_caught() -> None:
    a = Import("testbed.sim.x", "testbed.drivers.y", ROOT, 1, False, "")
    b = Import("testbed.drivers.y", "testbed.sim.x", ROOT, 1, False, "")
    assert package_cycles([a, b]) == ["drivers <-> sim"]


LIGHT = {
    # `testbed --help`, scenario files, the protocols and the measures
    "testbed.cli, testbed.scenario, testbed.predict, testbed.metrics":
        ("torch", "casadi", "libsumo", "highway_env", "onnxruntime", "matplotlib", "cv2"),
    # a driver-only episode: no solver, no network, neither simulator until it starts
    "testbed.loop.episode, testbed.loop.outputs":
        ("torch", "casadi", "libsumo", "highway_env", "onnxruntime"),
}


@pytest.mark.parametrize("modules", sorted(LIGHT))
def test_light_paths_do_not_load_heavy_libraries(modules: str) -> None:
    """What the lazy imports are for: these imports load none of the heavy libraries."""
    import subprocess
    import sys

    code = (f"import sys, {modules}; "
            f"print(sorted(m for m in {LIGHT[modules]!r} if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.strip() == "[]"
