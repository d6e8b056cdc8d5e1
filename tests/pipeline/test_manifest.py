"""The append-only manifest survives a partial last line."""
import json

import pytest

from vibroelasto.pipeline.manifest import Manifest


def test_append_and_read_back(tmp_path):
    m = Manifest(tmp_path)
    m.append({"input": "a.h5", "status": "failed", "error": "bad"})
    m.append({"input": "a.h5", "status": "ok", "figures": {"x": float("nan")}})
    m.append({"input": "b.h5", "status": "ok"})
    recs = m.records()
    assert [r["status"] for r in recs] == ["failed", "ok", "ok"]
    assert m.last_by_input()["a.h5"]["status"] == "ok"
    assert recs[1]["figures"]["x"] is None          # NaN is not JSON: written as null
    lines = m.path.read_text().splitlines()
    assert all(json.loads(line) for line in lines)  # one JSON object per line


def test_partial_last_line_is_skipped_and_closed(tmp_path):
    m = Manifest(tmp_path)
    m.append({"input": "a.h5", "status": "ok"})
    with open(m.path, "a") as fh:                    # a writer killed mid-line
        fh.write('{"input": "b.h5", "sta')
    assert [r["input"] for r in m.records()] == ["a.h5"]
    m.append({"input": "c.h5", "status": "ok"})
    assert [r["input"] for r in m.records()] == ["a.h5", "c.h5"]


def test_status_is_checked(tmp_path):
    with pytest.raises(ValueError, match="status='done' must be one of"):
        Manifest(tmp_path).append({"input": "a", "status": "done"})
