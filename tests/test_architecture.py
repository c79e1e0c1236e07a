"""The room map of docs/architecture.md, held by the import graph: layers, CLIs, bench/, cycles, file size.

Pure `ast` over the source files (nothing of the package is imported), function-local imports
included, so an import hidden inside a function counts like one at the top of a module.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Source folder -> the package it installs as (pyproject.toml's package-dir).
PACKAGES = {"fova_warp": "fova_warp", "kernels": "fova_warp.kernels", "nets": "fova_warp.nets"}

# The command-line modules. Only `python -m` and tests import them; libraries never do, so a CLI
# can be thin and change its options without moving anything else. Keep this list in step with
# the CLIs of docs/architecture.md (a new CLI module goes here too).
CLI_MODULES = frozenset(
    {
        "fova_warp.train",
        "fova_warp.evaluate",
        "fova_warp.predict",
        "fova_warp.compare",
        "fova_warp.viz",
        "fova_warp.data.synth",
    }
)

# What each layer must not import (a module name or any of its submodules).
KERNELS_MAY_NOT_IMPORT = ("torch",)
NETS_MAY_NOT_IMPORT = ("warp", "fova_warp.kernels", "fova_warp.ops", "fova_warp._warp")

MAX_PRODUCT_LINES = 800


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    name: str  # the fully qualified name imported (`from a import b` gives `a.b`)
    base: str  # the module part alone (`a` for `from a import b`)
    line: int


def _module_name(path: Path, folder: str) -> str:
    rel = path.relative_to(ROOT / folder).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join([PACKAGES[folder], *parts])


@cache
def product_files() -> dict[str, Path]:
    """Module name -> source file for every product module."""
    files = {}
    for folder in PACKAGES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            files[_module_name(path, folder)] = path
    return files


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _imports_of(module: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module.split(".") if _is_package(path) else module.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [Import(module, a.name, a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package[: len(package) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out += [Import(module, f"{base}.{a.name}", base, node.lineno) for a in node.names if a.name != "*"]
            if any(a.name == "*" for a in node.names):
                out.append(Import(module, base, base, node.lineno))
    return out


@cache
def all_imports() -> tuple[Import, ...]:
    return tuple(imp for module, path in product_files().items() for imp in _imports_of(module, path))


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _resolve(name: str) -> str | None:
    """The product module that `name` lives in (the longest module prefix), or None."""
    files = product_files()
    while name and name not in files:
        name = name.rpartition(".")[0]
    return name or None


@cache
def _reexports(package: str) -> dict[str, str]:
    """Names a package's __init__ takes from its own submodules -> the module defining them."""
    out = {}
    for imp in _imports_of(package, product_files()[package]):
        target = _resolve(imp.name)
        if target and target != package and _within(target, package):
            out[imp.name.rpartition(".")[2]] = target
    return out


def _edge_target(imp: Import) -> str | None:
    """The module an import depends on; a name re-exported by a package resolves to its source."""
    target = _resolve(imp.name)
    seen = set()
    while target and _is_package(product_files()[target]) and target not in seen:
        seen.add(target)
        attr = imp.name[len(target) + 1 :].split(".")[0] if imp.name != target else ""
        source = _reexports(target).get(attr)
        if source is None:
            break
        target = source
    return target


@cache
def graph() -> dict[str, dict[str, list[int]]]:
    """module -> {imported product module: lines}. A package's imports of its own submodules
    (its re-exports) are left out: they are not a design dependency."""
    edges: dict[str, dict[str, list[int]]] = {m: {} for m in product_files()}
    for imp in all_imports():
        target = _edge_target(imp)
        if target is None or target == imp.module:
            continue
        if _is_package(product_files()[imp.module]) and _within(target, imp.module):
            continue
        edges[imp.module].setdefault(target, []).append(imp.line)
    return edges


def _where(imp: Import) -> str:
    return f"{imp.module} imports {imp.name} (line {imp.line})"


def _reachable(module: str) -> set[str]:
    """Product modules that `module` imports, directly or through others."""
    seen, todo = set(), [module]
    while todo:
        for target in graph()[todo.pop()]:
            if target not in seen:
                seen.add(target)
                todo.append(target)
    return seen


def _layer_breaches(layer: str, forbidden: tuple[str, ...]) -> list[str]:
    """Imports of `forbidden` by the layer's modules, directly or through other product modules."""

    def hits(i: Import) -> bool:
        return any(_within(i.base, x) or _within(i.name, x) for x in forbidden)

    by_module: dict[str, list[Import]] = {}
    for i in all_imports():
        by_module.setdefault(i.module, []).append(i)
    bad = [_where(i) for i in all_imports() if _within(i.module, layer) and hits(i)]
    for m in (m for m in product_files() if _within(m, layer)):
        for r in sorted(_reachable(m)):
            if not _within(r, layer) and any(hits(i) for i in by_module.get(r, [])):
                bad.append(
                    f"{m} reaches {r}, which imports {', '.join(sorted({i.name for i in by_module[r] if hits(i)}))}"
                )
    return bad


def test_kernels_never_import_torch():
    bad = _layer_breaches("fova_warp.kernels", KERNELS_MAY_NOT_IMPORT)
    assert not bad, "kernels/ is Warp only, torch lives in fova_warp/ops/: " + "; ".join(bad)


def test_nets_never_import_warp_or_the_glue():
    bad = _layer_breaches("fova_warp.nets", NETS_MAY_NOT_IMPORT)
    assert not bad, "nets/ is torch only, it gets sweeps and warps from its caller: " + "; ".join(bad)


def test_no_module_imports_a_cli_module():
    bad = [
        f"{m} imports {t} (line {', '.join(map(str, sorted(set(lines))))})"
        for m, targets in graph().items()
        for t, lines in targets.items()
        if t in CLI_MODULES
    ]
    assert not bad, "CLI modules import libraries, never the other way round or each other: " + "; ".join(bad)


def test_cli_list_names_existing_modules():
    missing = sorted(CLI_MODULES - product_files().keys())
    assert not missing, f"CLI_MODULES names modules that do not exist: {missing}"


def _bench_uses(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names if _within(a.name, "bench")]
        elif isinstance(node, ast.ImportFrom) and not node.level and _within(node.module or "", "bench"):
            found.append(f"line {node.lineno}: from {node.module} import ...")
        elif isinstance(node, ast.Attribute) and node.attr == "path":
            # Editing the module search path reaches bench/ (or anything else) without an import.
            if isinstance(node.value, ast.Name) and node.value.id == "sys":
                found.append(f"line {node.lineno}: sys.path")
    return found


def test_neither_tests_nor_product_reach_into_bench():
    files = list(product_files().values()) + sorted((ROOT / "tests").rglob("*.py"))
    bad = [f"{p.relative_to(ROOT)} {use}" for p in files for use in _bench_uses(p)]
    assert not bad, "bench/ reuses tests/ and the product, never the other way round (no sys.path games): " + (
        "; ".join(bad)
    )


def _cycles(edges: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(edges[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(edges[w])))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return sorted(found)


def test_no_import_cycles():
    edges = graph()
    described = []
    for comp in _cycles(edges):
        inner = [
            f"{m} -> {t} (line {', '.join(map(str, sorted(set(edges[m][t]))))})"
            for m in comp
            for t in sorted(edges[m])
            if t in comp
        ]
        described.append(" <-> ".join(comp) + ": " + "; ".join(inner))
    assert not described, "import cycles (function-local imports included): " + " | ".join(described)


def test_no_product_file_over_the_limit():
    big = []
    for path in product_files().values():
        lines = len(path.read_text().splitlines())
        if lines > MAX_PRODUCT_LINES:
            big.append(f"{path.relative_to(ROOT)} ({lines} lines)")
    assert not big, f"product files over {MAX_PRODUCT_LINES} lines (split along their seams): " + ", ".join(big)


def test_cycle_finder_sees_a_planted_cycle():
    # The finder itself: a three-module ring is found, a chain is not.
    ring = {"a": {"b": [1]}, "b": {"c": [1]}, "c": {"a": [1]}, "d": {"a": [1]}}
    assert _cycles(ring) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": [1]}, "b": {}, "c": {"a": [1]}}) == []
