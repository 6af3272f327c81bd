"""Atomic writes, manifests and msgpack checkpoints with one-line load errors; the commands'
run folders (tasks.commands.run_folder, tasks.commands.staging)."""

from __future__ import annotations

import hashlib
import json
import os
import time

import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from fapl_jax import artifacts
from fapl_jax.errors import UserError
from tasks.commands import run_folder, staging

PARAMS = {"dense": {"kernel": np.arange(6, dtype=np.float32).reshape(2, 3),
                    "bias": np.zeros(3, np.float32)},
          "gru": {"h": np.ones((4,), np.float32), "step": np.array(3, np.int32)}}


def _manifest(task="classification"):
    return artifacts.make_manifest(task, 7, {"lr": 0.1}, time.time(), role="test")


def _assert_one_line_naming(exc_info, path, *words):
    msg = str(exc_info.value)
    assert "\n" not in msg, msg
    assert str(path) in msg, msg
    for w in words:
        assert w in msg, msg


def test_atomic_write_leaves_no_temp_files(tmp_path):
    target = tmp_path / "sub" / "out.bin"
    artifacts.atomic_write_bytes(target, b"first")
    artifacts.atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert sorted(os.listdir(target.parent)) == ["out.bin"]
    artifacts.atomic_write_json(tmp_path / "x.json", {"b": 1, "a": [1, 2]})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": [1, 2], "b": 1}
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    assert (target.stat().st_mode & 0o777) == 0o644  # readable when shipped (not mkstemp's 0600)


def test_atomic_write_failure_keeps_old_file_and_cleans_up(tmp_path, monkeypatch):
    target = tmp_path / "out.bin"
    artifacts.atomic_write_bytes(target, b"old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(artifacts.os, "replace", boom)
    with pytest.raises(OSError):
        artifacts.atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.bin"]


def test_make_manifest_fields():
    m = _manifest()
    for k in ("task", "seed", "command", "config", "code_version", "versions", "wall_time_s",
              "created", "role"):
        assert k in m
    assert m["task"] == "classification" and m["seed"] == 7 and m["config"] == {"lr": 0.1}
    assert m["wall_time_s"] >= 0 and m["code_version"].startswith("0.1.0")
    json.dumps(m)  # JSON-ready


def test_checkpoint_round_trip(tmp_path):
    path = tmp_path / "ckpt.msgpack"
    manifest = _manifest()
    sha = artifacts.save_checkpoint(path, PARAMS, manifest)
    assert sha == hashlib.sha256(path.read_bytes()).hexdigest()
    template = {"dense": {"kernel": jnp.zeros((2, 3)), "bias": jnp.zeros(3)},
                "gru": {"h": jnp.zeros(4), "step": jnp.zeros((), jnp.int32)}}
    params, loaded_manifest = artifacts.load_checkpoint(path, template, "classification")
    assert loaded_manifest == manifest
    np.testing.assert_array_equal(params["dense"]["kernel"], PARAMS["dense"]["kernel"])
    np.testing.assert_array_equal(params["gru"]["h"], PARAMS["gru"]["h"])
    assert int(params["gru"]["step"]) == 3
    assert os.listdir(tmp_path) == ["ckpt.msgpack"]  # atomic: no temp file left


def test_checkpoint_round_trip_of_jax_arrays_and_empty_params(tmp_path):
    path = tmp_path / "j.msgpack"
    artifacts.save_checkpoint(path, {"w": jnp.ones((2, 2), jnp.float32)}, _manifest())
    params, _ = artifacts.load_checkpoint(path, {"w": jnp.zeros((2, 2))}, "classification")
    np.testing.assert_array_equal(params["w"], np.ones((2, 2)))


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "fmp2.msgpack"
    artifacts.save_checkpoint(path, PARAMS, _manifest())
    return path


def test_load_for_another_task_is_a_user_error(saved):
    with pytest.raises(UserError) as exc:
        artifacts.load_checkpoint(saved, PARAMS, "localization")
    _assert_one_line_naming(exc, saved, "classification", "localization", "train.py")


@pytest.mark.parametrize("change", ["shape", "missing", "extra"])
def test_load_with_other_shapes_is_a_user_error(saved, change):
    template = {k: dict(v) for k, v in PARAMS.items()}
    if change == "shape":
        template["dense"]["kernel"] = np.zeros((3, 3), np.float32)
    elif change == "missing":
        template["dense"]["extra"] = np.zeros(2, np.float32)
    else:
        del template["gru"]["h"]
    with pytest.raises(UserError) as exc:
        artifacts.load_checkpoint(saved, template, "classification")
    _assert_one_line_naming(exc, saved, "does not match")


def test_load_missing_file_is_a_user_error(tmp_path):
    path = tmp_path / "nope.msgpack"
    with pytest.raises(UserError) as exc:
        artifacts.load_checkpoint(path, PARAMS, "classification", hint="make it first")
    _assert_one_line_naming(exc, path, "not found: make it first")
    with pytest.raises(UserError) as exc:  # a run folder's checkpoint: the rebuild command
        run_folder.load_run_checkpoint(path, PARAMS, "classification")
    _assert_one_line_naming(exc, path, "not found", "train.py --task classification")


@pytest.mark.parametrize("content", ["truncated", "garbage", "empty", "int", "other-dict",
                                     "schema"])
def test_load_corrupt_file_is_a_user_error(saved, content):
    blob = saved.read_bytes()
    data = {
        "truncated": blob[: len(blob) // 2],
        "garbage": bytes(range(256)) * 4,
        "empty": b"",
        "int": serialization.msgpack_serialize(7),
        "other-dict": serialization.msgpack_serialize({"weights": np.zeros(3)}),
        "schema": serialization.msgpack_serialize(
            {"schema": "fapl-jax/checkpoint/0", "manifest": json.dumps(_manifest()),
             "params": serialization.to_state_dict(PARAMS)}),
    }[content]
    saved.write_bytes(data)
    with pytest.raises(UserError) as exc:
        artifacts.load_checkpoint(saved, PARAMS, "classification")
    _assert_one_line_naming(exc, saved)


def test_verify_files(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    artifacts.atomic_write_bytes(a, b"alpha")
    artifacts.atomic_write_bytes(b, b"beta")
    hashes = {"a.bin": artifacts.file_sha256(a), "b.bin": artifacts.file_sha256(b)}
    assert hashes["a.bin"] == hashlib.sha256(b"alpha").hexdigest()
    run_folder.verify_files(tmp_path, hashes, "rebuild it")  # no error
    b.write_bytes(b"BETA")
    with pytest.raises(UserError) as exc:
        run_folder.verify_files(tmp_path, hashes, "rebuild it")
    _assert_one_line_naming(exc, b, "sha256", "rebuild it")
    a.unlink()
    with pytest.raises(UserError) as exc:
        run_folder.verify_files(tmp_path, hashes, "rebuild it")
    _assert_one_line_naming(exc, a, "missing")


def test_json_is_strict_with_nan_as_null(tmp_path):
    path = tmp_path / "r.json"
    artifacts.atomic_write_json(path, {"tns": float("nan"), "x": [1.0, float("inf")], "k": 2})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"tns": None, "x": [1.0, None], "k": 2}


# ------------------------------------------------------------------ run manifests, staging

def _run_folder(folder, task="classification"):
    artifacts.atomic_write_bytes(folder / "pi0.msgpack", b"pi0")
    artifacts.atomic_write_json(folder / "manifest.json", {
        "task": task, "files": {"pi0.msgpack": artifacts.file_sha256(folder / "pi0.msgpack")}})
    return folder


def test_run_manifest_of_another_task_names_both_tasks(tmp_path):
    folder = _run_folder(tmp_path, "reorientation")
    with pytest.raises(UserError) as exc:
        run_folder.read_run_manifest(folder, "classification", ())
    assert str(exc.value) == (f"{folder} holds a reorientation checkpoint; --task "
                              "classification needs one made by train.py --task classification")


def test_run_manifest_of_a_missing_folder_says_missing(tmp_path):
    with pytest.raises(UserError) as exc:
        run_folder.read_run_manifest(tmp_path / "gone", "classification", ())
    _assert_one_line_naming(exc, tmp_path / "gone", "missing")


def test_staged_folder_swaps_in_a_finished_run(tmp_path):
    out = _run_folder(tmp_path / "run")
    old_inode = (out / "pi0.msgpack").stat().st_ino
    with staging.staged_folder(out) as work:
        assert work == tmp_path / ".run.partial"
        assert (work / "pi0.msgpack").stat().st_ino == old_inode  # linked, not copied
        artifacts.atomic_write_bytes(work / "fmp2.msgpack", b"new")
        assert not (out / "fmp2.msgpack").exists()  # the old run is untouched until the end
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert (out / "fmp2.msgpack").read_bytes() == b"new"
    assert (out / "pi0.msgpack").read_bytes() == b"pi0"


def test_staged_folder_keeps_the_old_run_when_interrupted(tmp_path):
    out = _run_folder(tmp_path / "run")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(KeyboardInterrupt):
        with staging.staged_folder(out) as work:
            artifacts.atomic_write_bytes(work / "pi0.msgpack", b"half-trained")
            raise KeyboardInterrupt
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert (work / "pi0.msgpack").read_bytes() == b"half-trained"  # kept for the rerun
    with staging.staged_folder(out) as again:
        assert again == work and (again / "pi0.msgpack").read_bytes() == b"half-trained"
    assert (out / "pi0.msgpack").read_bytes() == b"half-trained"
    assert not work.exists()


def test_staged_folder_into_a_new_path(tmp_path):
    out = tmp_path / "a" / "new"
    with staging.staged_folder(out) as work:
        artifacts.atomic_write_json(work / "manifest.json", {"task": "x"})
    assert json.loads((out / "manifest.json").read_text()) == {"task": "x"}
    assert os.listdir(tmp_path / "a") == ["new"]


def test_swap_in_without_renameat2(tmp_path, monkeypatch):
    out, work = _run_folder(tmp_path / "run"), tmp_path / "w"
    work.mkdir()
    (work / "x").write_text("new")
    monkeypatch.setattr(staging, "_exchange", lambda a, b: False)
    staging.swap_in(work, out)
    assert [p.name for p in out.iterdir()] == ["x"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
