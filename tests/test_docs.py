"""The documentation as a user meets it: the README's Python quick start and every public
entry point's ``Examples`` run; every entry point documents its parameters; every module is
named in docs/ARCHITECTURE.md; every reference to a document points inside the repository.
"""
from __future__ import annotations

import doctest
import importlib
import inspect
import re
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "vibroelasto"
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE

#: The public entry points a notebook reaches first: each has numpydoc ``Parameters``
#: (``Attributes`` for a result), ``Returns`` (functions) and ``Examples`` that run.
ENTRY_POINTS = [
    "vibroelasto.io.read_rf", "vibroelasto.io.RFScan", "vibroelasto.io.RFScan.plot",
    "vibroelasto.io.write_native",
    "vibroelasto.tracking.track_scan", "vibroelasto.tracking.track",
    "vibroelasto.tracking.TrackingParams", "vibroelasto.tracking.Displacements",
    "vibroelasto.tracking.Displacements.plot", "vibroelasto.tracking.axial_strain",
    "vibroelasto.compensation.compensate", "vibroelasto.compensation.CompensationParams",
    "vibroelasto.identification.identify", "vibroelasto.identification.identify_array",
    "vibroelasto.identification.IdentificationParams", "vibroelasto.identification.TFParams",
    "vibroelasto.identification.MSDParams", "vibroelasto.identification.InversionParams",
    "vibroelasto.identification.IdentificationResult",
    "vibroelasto.identification.IdentificationResult.plot",
    "vibroelasto.data.simulate.simulate", "vibroelasto.data.ScanConfig",
    "vibroelasto.data.simulate_scan", "vibroelasto.data.named_phantom",
    "vibroelasto.data.load_phantom",
    "vibroelasto.pipeline.load_config", "vibroelasto.pipeline.run_scan",
    "vibroelasto.pipeline.run_batch", "vibroelasto.pipeline.identification_plan",
    "vibroelasto.evaluation.elastogram_quality", "vibroelasto.plotting.draw_image",
    "vibroelasto.controlsim.tune_dr", "vibroelasto.controlsim.operational_range",
]


def _resolve(name: str):
    parts = name.split(".")
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(name)


def _kind(obj) -> str:
    if inspect.isclass(obj):
        return "result" if "Attributes" in (obj.__doc__ or "") else "params"
    return "function"


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_an_entry_point_documents_itself(name):
    doc = inspect.getdoc(_resolve(name)) or ""
    kind = _kind(_resolve(name))
    needed = {"function": ("Parameters", "Returns", "Examples"),
              "params": ("Parameters", "Examples"),
              "result": ("Attributes", "Examples")}[kind]
    missing = [s for s in needed if not re.search(rf"^{s}\n-+$", doc, re.M)]
    assert not missing, f"{name} lacks the numpydoc sections {missing}"


@pytest.fixture
def namespace(tmp_path):
    return {"tmp": tmp_path}


def _run(test: doctest.DocTest) -> None:
    import matplotlib.pyplot as plt

    out: list = []
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    try:
        runner.run(test, out=out.append)
    finally:
        plt.close("all")
    assert runner.failures == 0, "".join(out)


#: Entry points whose examples run a whole pipeline or identification (over 5 s each,
#: measured with --durations on this 2-core machine: run_batch 12.9 s, identify_array
#: 6.7 s, run_scan 5.6 s): left out of `make test-fast`, run by `make test`.
SLOW_EXAMPLES = {"vibroelasto.pipeline.run_batch", "vibroelasto.identification.identify_array",
                 "vibroelasto.pipeline.run_scan"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n in SLOW_EXAMPLES else n for n in ENTRY_POINTS])
def test_an_entry_points_examples_run(name, namespace):
    obj = _resolve(name)
    tests = [t for t in doctest.DocTestFinder(recurse=False).find(obj, name, globs=namespace)
             if t.examples]
    assert tests, f"{name} has no example"
    for t in tests:
        _run(t)


def _readme_python() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^## From Python\n.*?```python\n(.*?)```", text, re.S | re.M)
    assert m, "README.md has no 'From Python' block"
    return m.group(1)


@pytest.mark.slow      # a simulated scan through the pipeline: 11 s
def test_the_readme_quick_start_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    block = _readme_python()
    assert 6 <= len([ln for ln in block.splitlines() if ln.startswith(">>>")]) <= 20
    _run(doctest.DocTestParser().get_doctest(block, {}, "README.md", "README.md", 0))


def test_the_architecture_names_every_module():
    # every module by its path below vibroelasto/ (`io/readers.py`; a package by its folder,
    # `io/`; the root's by `__init__.py`, `__main__.py`)
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`([A-Za-z_][\w./]*)`", text))
    missing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel.endswith("/__init__.py"):
            rel = rel[:-len("__init__.py")]
        if rel not in named and f"vibroelasto/{rel}" not in named:
            missing.append(rel)
    assert not missing, f"docs/ARCHITECTURE.md does not name {missing}"


def test_every_document_referred_to_is_in_the_repository():
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted(PACKAGE.rglob("*.py")), *sorted((ROOT / "tests").rglob("*.py")),
             *sorted((ROOT / "benchmarks").glob("*.py"))]
    bad = []
    for f in files:
        text = f.read_text(encoding="utf-8")
        if "EQUATIONS.md" in text and f.name != "test_docs.py":
            bad.append(f"{f.relative_to(ROOT)}: cites EQUATIONS.md (outside the repository)")
        for ref in re.findall(r"\b(docs/[\w.-]+\.md)", text):
            if not (ROOT / ref).is_file():
                bad.append(f"{f.relative_to(ROOT)}: {ref} does not exist")
    assert not bad, "\n".join(bad)
