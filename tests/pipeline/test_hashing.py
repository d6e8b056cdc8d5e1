"""The code version products are reused across: package version and source hash."""
import shutil

import pytest

import vibroelasto
from vibroelasto.pipeline import hashing


def _tree(root, files):
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root / "__init__.py"


def _sha(init):
    hashing.source_sha256.cache_clear()
    try:
        return hashing.source_sha256(init.parent)
    finally:
        hashing.source_sha256.cache_clear()


def test_source_hash_follows_the_code_not_its_location(tmp_path):
    files = {"__init__.py": "", "a.py": "x = 1\n", "sub/b.py": "y = 2\n", "notes.txt": "-"}
    first = _sha(_tree(tmp_path / "one" / "pkg", files))
    # the same sources elsewhere (another install, another clone): the same hash
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    assert _sha(tmp_path / "two" / "pkg" / "__init__.py") == first
    # a file that is not Python source does not count
    (tmp_path / "two" / "pkg" / "notes.txt").write_text("changed")
    assert _sha(tmp_path / "two" / "pkg" / "__init__.py") == first
    # one character of one source file changes it, and so does a renamed file
    (tmp_path / "two" / "pkg" / "sub" / "b.py").write_text("y = 3\n")
    assert _sha(tmp_path / "two" / "pkg" / "__init__.py") != first
    (tmp_path / "two" / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "two" / "pkg" / "sub" / "b.py").rename(tmp_path / "two" / "pkg" / "sub" / "c.py")
    assert _sha(tmp_path / "two" / "pkg" / "__init__.py") != first


def test_code_version_is_the_version_and_the_source_hash():
    v = hashing.code_version()
    assert v == f"{vibroelasto.__version__}+src.{hashing.source_sha256()[:12]}"


class _Client:
    """Stands in for a dask Client: ``run`` returns each worker's answer."""

    def __init__(self, answers):
        self.answers = answers

    def run(self, fn):
        return dict(self.answers)


def test_dask_workers_with_other_code_are_refused():
    from vibroelasto.errors import ConfigError
    from vibroelasto.pipeline.executors import _worker_version, check_worker_versions

    mine = hashing.code_version()
    assert _worker_version() == mine                     # what each worker reports
    check_worker_versions(_Client({"tcp://a": mine, "tcp://b": mine}))
    edited = mine.split("+")[0] + "+src.000000000000"    # same version, edited sources
    with pytest.raises(ConfigError, match=r"tcp://b has .*\+src\.000000000000"):
        check_worker_versions(_Client({"tcp://a": mine, "tcp://b": edited}))
    with pytest.raises(ConfigError, match="no workers"):
        check_worker_versions(_Client({}))


def test_the_input_hash_of_a_metaimage_header_covers_its_data_file(tmp_path):
    # a .mhd header names its data file: a changed .raw with the same header is another
    # input (the products made from the old data are stale)
    import numpy as np

    from vibroelasto.testing import write_metaimage_fixture

    rf = np.zeros((2, 3, 8), np.float32)
    path = write_metaimage_fixture(tmp_path / "s.mhd", rf)
    before = hashing.input_sha256(path)
    raw = next(p for p in tmp_path.iterdir() if p.suffix != ".mhd")
    raw.write_bytes(np.ones(rf.size, "<f4").tobytes())
    assert hashing.input_sha256(path) != before
