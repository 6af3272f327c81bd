"""Table schema: round trip, and one-line errors for corrupted or inconsistent files."""

import numpy as np
import pytest

from tasks.reorientation.selfassess import tables


def _table(n=3):
    rng = np.random.default_rng(0)
    c = tables.NUM_CANDIDATES
    passed = rng.random((n, c)) < 0.3
    t = {k: np.zeros((n,) + shape, dt) for k, (dt, shape) in tables.FIELDS.items()}
    t["index"] = np.arange(n, dtype=np.int64)
    t["initial_pose"][:] = t["target_pose"][:] = np.eye(4)
    t["candidate_pose"][:] = np.eye(4)
    t["passed"] = passed
    t["cost"] = np.where(passed, 10.0, np.inf).astype(np.float32)
    t["reason"] = np.where(passed, 0, 3).astype(np.int8)
    return t


def test_round_trip(tmp_path):
    p = str(tmp_path / "t.npz")
    tables.save_table(p, _table())
    t = tables.load_table(p)
    for k, v in _table().items():
        assert np.array_equal(t[k], v) and t[k].dtype == v.dtype


def _one_line_error(path):
    with pytest.raises(tables.TableError) as e:
        tables.load_table(path)
    msg = str(e.value)
    assert "\n" not in msg and path in msg
    return msg


def test_corrupted_shard_gives_one_line_error(tmp_path):
    p = str(tmp_path / "shard-00000.npz")
    tables.save_table(p, _table())
    data = open(p, "rb").read()
    open(p, "wb").write(data[: len(data) // 2])
    assert "unreadable" in _one_line_error(p)
    open(p, "wb").write(b"not a zip file at all")
    assert "rerun the generator" in _one_line_error(p)
    assert "no such file" in _one_line_error(str(tmp_path / "missing.npz"))


def test_inconsistent_tables_are_rejected(tmp_path):
    t = _table()
    t["cost"][0, 0] = np.nan
    with pytest.raises(tables.TableError, match="cost"):
        tables.save_table(str(tmp_path / "a.npz"), t)
    t = _table()
    t["reason"] = t["reason"].astype(np.int32)
    with pytest.raises(tables.TableError, match="reason"):
        tables.save_table(str(tmp_path / "b.npz"), t)
    t = _table()
    del t["passed"]
    with pytest.raises(tables.TableError, match="missing"):
        tables.save_table(str(tmp_path / "c.npz"), t)
    p = str(tmp_path / "d.npz")
    arrays = dict(_table(), schema_version=np.int32(99))
    np.savez(p, **arrays)
    assert "schema_version" in _one_line_error(p)


def test_split_checked_against_manifest(tmp_path):
    import hashlib
    import json
    p = tmp_path / "test.npz"
    tables.save_table(str(p), _table())
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    (tmp_path / "manifest.json").write_text(json.dumps({"splits": {"test": {"sha256": digest, "num_samples": 3}}}))
    t, m = tables.load_split("test", str(tmp_path))
    assert len(t["index"]) == 3
    (tmp_path / "manifest.json").write_text(json.dumps({"splits": {"test": {"sha256": "0" * 64, "num_samples": 3}}}))
    with pytest.raises(tables.TableError, match="sha256"):
        tables.load_split("test", str(tmp_path))
    with pytest.raises(tables.TableError, match="no split 'train'"):
        tables.load_split("train", str(tmp_path))
