"""The layering rules of docs/ARCHITECTURE.md, checked over the package's imports.

Static: every ``import`` and ``from ... import`` statement of every module of the package is
read with :mod:`ast` (those inside functions too: an import hidden in a function to dodge a
cycle is still a dependency), never by running the code.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from vibroelasto._util.toml import parse_toml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "vibroelasto"

#: What each part of the package may import besides itself (docs/ARCHITECTURE.md).
#: "vibroelasto" is the root ``__init__`` (the version, and the top-level functions
#: imported when first used).
BASE = {"vibroelasto", "vibroelasto.errors", "vibroelasto._util"}
DRAWN = BASE | {"vibroelasto.plotting"}
ALLOWED = {
    "vibroelasto.errors": set(),
    "vibroelasto._util": {"vibroelasto.errors"},
    "vibroelasto.plotting": BASE,
    "vibroelasto.io": DRAWN,
    "vibroelasto.tracking": DRAWN | {"vibroelasto.io"},
    "vibroelasto.compensation": BASE | {"vibroelasto.io", "vibroelasto.tracking"},
    "vibroelasto.controlsim": BASE,
    "vibroelasto.mechanics": BASE,
    "vibroelasto.identification": DRAWN | {"vibroelasto.io", "vibroelasto.tracking",
                                           "vibroelasto.compensation",
                                           "vibroelasto.mechanics"},
    "vibroelasto.data": BASE | {"vibroelasto.io", "vibroelasto.controlsim",
                                "vibroelasto.mechanics"},
    "vibroelasto.evaluation": BASE,
    "vibroelasto.testing": BASE | {"vibroelasto.io", "vibroelasto.tracking",
                                   "vibroelasto.data"},
    "vibroelasto.pipeline": DRAWN | {"vibroelasto.io", "vibroelasto.tracking",
                                     "vibroelasto.compensation",
                                     "vibroelasto.identification", "vibroelasto.data",
                                     "vibroelasto.controlsim", "vibroelasto.evaluation",
                                     "vibroelasto.mechanics"},
}
ALLOWED["vibroelasto.cli"] = ALLOWED["vibroelasto.pipeline"] | {"vibroelasto.pipeline"}
ALLOWED["vibroelasto.__main__"] = {"vibroelasto.cli"}
ALLOWED["vibroelasto"] = {"vibroelasto._util", "vibroelasto.io", "vibroelasto.tracking",
                          "vibroelasto.compensation", "vibroelasto.identification",
                          "vibroelasto.data"}

#: Distribution name -> the module it provides, for the runtime dependencies.
IMPORT_NAMES = {"opencv-python-headless": "cv2", "pillow": "PIL", "scikit-fem": "skfem"}
#: Modules a declared dependency installs with it: numba's own compiler, llvmlite, which
#: the kernels' intrinsics use directly.
PROVIDED_BY = {"llvmlite": "numba", "mpl_toolkits": "matplotlib"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _imports(name: str, path: Path):
    """``(line, imported module, imported name or None)`` for every import statement; a
    ``from P import n`` naming a submodule ``P.n`` counts as an import of ``P.n``."""
    package = name if _is_package(name) else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                if sub in MODULES:
                    yield node.lineno, sub, None
                else:
                    yield node.lineno, source, alias.name


def _internal_edges():
    for name, path in MODULES.items():
        for line, target, what in _imports(name, path):
            if target == "vibroelasto" or target.startswith("vibroelasto."):
                yield name, line, target, what


def _part(module: str) -> str:
    """The part of the package a module belongs to (a key of ALLOWED)."""
    parts = module.split(".")
    return module if len(parts) == 1 else ".".join(parts[:2])


def test_the_scan_sees_the_whole_package():
    # a construction: the modules named in the layering table all exist
    assert set(ALLOWED) <= {_part(m) for m in MODULES}
    assert {_part(m) for m in MODULES} <= set(ALLOWED), "a new top-level part needs its rule"


def test_no_import_of_a_higher_layer():
    bad = []
    for name, line, target, _ in _internal_edges():
        here, there = _part(name), _part(target)
        if here != there and there not in ALLOWED[here]:
            bad.append(f"{MODULES[name].relative_to(ROOT)}:{line} imports {target}")
    assert not bad, "imports against docs/ARCHITECTURE.md:\n" + "\n".join(bad)


def test_nothing_outside_the_cli_imports_it():
    bad = [f"{MODULES[n].relative_to(ROOT)}:{line}" for n, line, target, _ in _internal_edges()
           if _part(target) == "vibroelasto.cli" and _part(n) not in ("vibroelasto.cli",
                                                                      "vibroelasto.__main__")]
    assert not bad


def test_no_submodule_imports_its_own_package_init():
    bad = []
    for name, line, target, what in _internal_edges():
        if _is_package(target) and name != target and name.startswith(target + "."):
            bad.append(f"{MODULES[name].relative_to(ROOT)}:{line} imports "
                       f"{target}{'.' + what if what else ''} from its package's __init__")
    assert not bad, "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph)))
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_constructed_cycle():
    # a construction: a -> b -> c -> a is one cycle; d hangs off it
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}) == [["a", "b", "c"]]


def test_no_import_cycle_between_modules():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, _, target, _ in _internal_edges():
        if target in MODULES and target != name:
            graph[name].add(target)
    assert _cycles(graph) == []


def _third_party_imports() -> dict[str, set[str]]:
    std = set(sys.stdlib_module_names)
    found: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        for _, target, _ in _imports(name, path):
            top = target.partition(".")[0]
            if top and top != "vibroelasto" and top not in std:
                found.setdefault(top, set()).add(name)
    return found


def _requirement_name(req: str) -> str:
    for sep in "<>=!~;[ ":
        req = req.partition(sep)[0]
    return req.strip().lower()


def _dependencies():
    project = parse_toml((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    runtime = {_requirement_name(r) for r in project["dependencies"]}
    extras = {_requirement_name(r) for reqs in project["optional-dependencies"].values()
              for r in reqs}
    return runtime, extras


def test_every_runtime_dependency_is_imported_by_the_package():
    runtime, _ = _dependencies()
    imported = set(_third_party_imports())
    unused = sorted(d for d in runtime if IMPORT_NAMES.get(d, d) not in imported)
    assert not unused, (f"runtime dependencies no module of the package imports: {unused}; "
                        "move them to an extra (bench, test) in pyproject.toml")


def test_every_third_party_import_is_declared():
    runtime, extras = _dependencies()
    declared = {IMPORT_NAMES.get(d, d) for d in runtime | extras}
    undeclared = {m: sorted(users) for m, users in _third_party_imports().items()
                  if m not in declared and PROVIDED_BY.get(m) not in declared}
    assert not undeclared, f"imported but not declared in pyproject.toml: {undeclared}"


@pytest.mark.parametrize("rule", ["vibroelasto.io", "vibroelasto.tracking",
                                  "vibroelasto.identification"])
def test_lower_layers_import_no_stage_above_them(rule):
    # the issue's own statement of the rules, independent of the table above
    forbidden = {"vibroelasto.io": ("tracking", "identification", "controlsim", "data",
                                    "pipeline", "cli", "evaluation", "testing"),
                 "vibroelasto.tracking": ("identification", "controlsim", "data", "pipeline",
                                          "cli"),
                 "vibroelasto.identification": ("controlsim", "data", "pipeline", "cli")}
    bad = [(n, t) for n, _, t, _ in _internal_edges() if _part(n) == rule
           and _part(t) in {f"vibroelasto.{f}" for f in forbidden[rule]}]
    assert not bad
