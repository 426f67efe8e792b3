"""The package's shape is the architecture: one folder per stage, imports only downward (from a
stage to itself or to the stages before it), no import circle, and CONTRIBUTING.md's tree lists
exactly the modules there are. Reads the sources as text (ast); imports nothing of mate."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PKG = REPO / "python" / "mate"
STAGES = [
    "errors",
    "_extras",
    "files",
    "_core",
    "envs",
    "config",
    "algo",
    "interop",
    "training",
    "experiments",
    "export",
    "report",
    "analysis",
    "cli",
]
"""Every top-level module or subpackage of mate, in dependency order."""
ROOT_FILES = {"__init__", "__main__"}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, name: str) -> set[str]:
    """The mate modules `path` imports anywhere (top level, functions, TYPE_CHECKING blocks)."""
    mods = _modules()
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("mate")}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            if not base.startswith("mate"):
                continue
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base)
    return {m for m in out if m != "mate"}


def _stage(module: str) -> int:
    top = module.split(".")[1] if "." in module else ""
    return STAGES.index(top) if top in STAGES else -1


def test_every_module_belongs_to_a_stage() -> None:
    for name, path in _modules().items():
        if name == "mate" or path.stem in ROOT_FILES and name.count(".") == 1 and path.parent == PKG:
            continue
        assert _stage(name) >= 0, f"{name} is in no stage of {STAGES}"


def test_imports_point_only_to_the_same_or_earlier_stages() -> None:
    bad = []
    for name, path in _modules().items():
        if _stage(name) < 0:
            continue  # mate/__init__, __main__: the package's doors
        for target in _imports(path, name):
            if _stage(target) > _stage(name):
                bad.append(f"{name} -> {target}")
    assert bad == [], bad


def test_no_import_circle() -> None:
    mods = _modules()
    graph = {name: {t for t in _imports(path, name) if t in mods and t != name} for name, path in mods.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                scc.append(w)
                if w == v:
                    break
            # a package importing its own submodule (lazily, in __init__) is not a circle
            if len(scc) > 1 and not all(m.startswith(min(scc, key=len) + ".") or m == min(scc, key=len) for m in scc):
                circles.append(sorted(scc))

    for v in graph:
        if v not in index:
            visit(v)
    assert circles == [], circles


def test_contributing_tree_lists_exactly_the_modules() -> None:
    text = (REPO / "CONTRIBUTING.md").read_text()
    tree = text.split("python/mate/", 1)[1].split("\nmodels/", 1)[0]
    listed: set[str] = set()
    folder = ""
    for line in tree.splitlines()[1:]:
        if not line.startswith("  ") or not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        first = line.strip().split("   ")[0].strip()
        names = [n.strip() for n in first.split(",")]
        if indent == 2 and names[0].endswith("/"):
            folder = names[0]
            continue
        for n in names:
            if n.endswith(".py"):
                listed.add((folder if indent > 2 else "") + n)
    actual = {str(p.relative_to(PKG)) for p in PKG.rglob("*.py") if p.name not in ("__init__.py", "__main__.py")}
    assert actual - listed == set(), f"modules missing from CONTRIBUTING.md's tree: {sorted(actual - listed)}"
    assert listed - actual == set(), f"CONTRIBUTING.md lists modules that do not exist: {sorted(listed - actual)}"
