"""train.py / evaluate.py end to end on tiny configs (in-process), and their one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from flax import serialization

from fapl_jax import artifacts
from tests.conftest import ROOT

METHODS = ["RE", "LPRE", "SP", "FMP-1", "FMP-2"]


def _check_results(results: dict, num_samples: int, num_actions: int, fmp2_seeds: int):
    assert set(results) >= {"task", "split", "num_samples", "num_actions", "max_trials",
                            "methods", "manifest"}
    assert results["task"] == "classification"
    assert results["num_samples"] == num_samples
    assert results["num_actions"] == num_actions
    assert results["max_trials"] == 5
    assert sorted(results["methods"]) == sorted(METHODS)
    for name, m in results["methods"].items():
        assert set(m) >= {"tsr", "tns", "tsr_ci", "seeds"}, name
        assert 0.0 <= m["tsr"] <= 1.0, name
        lo, hi = m["tsr_ci"]
        assert 0.0 <= lo <= m["tsr"] <= hi <= 1.0, name
        if m["tsr"] > 0:
            assert 1.0 <= m["tns"] <= 5.0, name
        assert all(0.0 <= s["tsr"] <= 1.0 for s in m["seeds"]), name
    assert len(results["methods"]["FMP-2"]["seeds"]) == fmp2_seeds
    assert len(results["methods"]["SP"]["seeds"]) == 1
    # FMP-1 makes SP's decisions by construction
    assert results["methods"]["FMP-1"]["tsr"] == results["methods"]["SP"]["tsr"]
    assert results["methods"]["FMP-1"]["tns"] == results["methods"]["SP"]["tns"]
    # SP never does worse than LPRE's first pick + random, within T: SP >= top-1
    assert results["methods"]["SP"]["tsr"] >= results["pi0"]["top1"]
    assert results["methods"]["SP"]["tsr"] == pytest.approx(results["pi0"]["top5"])
    assert results["manifest"]["task"] == "classification"
    assert "trained_with" in results["manifest"]


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def logits_run(tmp_path_factory, logits_npz, train_script, evaluate_script):
    out = tmp_path_factory.mktemp("logits_run")
    rc_train = train_script.main(
        ["--task", "classification", "--train-logits", str(logits_npz["train"]),
         "--test-logits", str(logits_npz["test"]), "--num-updates", "20", "--seeds", "2",
         "--out", str(out / "ckpt")])
    rc_eval = evaluate_script.main(
        ["--task", "classification", "--checkpoints", str(out / "ckpt"), "--test-logits",
         str(logits_npz["test"]), "--out", str(out / "eval")])
    return out, rc_train, rc_eval


def test_logits_run_end_to_end(logits_run):
    out, rc_train, rc_eval = logits_run
    assert rc_train == 0 and rc_eval == 0
    assert sorted(p.name for p in (out / "ckpt").iterdir()) == [
        "curves.csv", "curves.png", "fmp2.msgpack", "manifest.json"]
    manifest = json.loads((out / "ckpt" / "manifest.json").read_text())
    assert manifest["task"] == "classification" and manifest["num_seeds"] == 2
    assert manifest["num_actions"] == 20 and manifest["source"]["kind"] == "logits"
    assert manifest["config"]["num_updates"] == 20
    assert np.isfinite(manifest["final_loss"]).all() and len(manifest["final_loss"]) == 2
    results = json.loads((out / "eval" / "results.json").read_text())
    _check_results(results, num_samples=64, num_actions=20, fmp2_seeds=2)
    assert results["split"].endswith("test.npz")
    assert len(results["methods"]["RE"]["seeds"]) == 5  # --eval-seeds default
    assert not [p for p in (out / "eval").iterdir() if p.name != "results.json"]


def test_digits_run_end_to_end(tmp_path, train_script, evaluate_script, capsys):
    ckpt = tmp_path / "ckpt"
    rc = train_script.main(["--task", "classification", "--pi0-epochs", "1", "--num-updates",
                            "20", "--seeds", "1", "--out", str(ckpt)])
    assert rc == 0
    assert sorted(p.name for p in ckpt.iterdir()) == ["curves.csv", "curves.png", "fmp2.msgpack",
                                                      "manifest.json", "pi0.msgpack"]
    rc = evaluate_script.main(["--task", "classification", "--checkpoints", str(ckpt),
                               "--out", str(tmp_path / "eval"), "--eval-seeds", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    for name in METHODS:
        assert name in printed
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    _check_results(results, num_samples=450, num_actions=10, fmp2_seeds=1)
    assert results["split"] == "digits/test"
    assert len(results["methods"]["RE"]["seeds"]) == 2
    # RE at its analytic value (p = 1 passing label of 10: T/A = 0.5), within 4 std errors
    re = results["methods"]["RE"]
    assert re["tsr_analytic"] == pytest.approx(0.5)
    assert abs(re["tsr"] - 0.5) < 4 * np.sqrt(0.25 / (2 * 450))


@pytest.mark.parametrize("script", ["train", "evaluate"])
def test_unknown_task_is_exit_2_with_one_line(script, train_script, evaluate_script, capsys):
    main = {"train": train_script, "evaluate": evaluate_script}[script].main
    assert main(["--task", "juggling"]) == 2
    _one_line_error(capsys, "juggling", "classification")


def test_unknown_task_from_a_real_process():
    proc = subprocess.run([sys.executable, "train.py", "--task", "juggling"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown task 'juggling'" in lines[0], proc.stderr


def test_missing_task_flag_is_a_usage_error(train_script, capsys):
    with pytest.raises(SystemExit) as exc:
        train_script.main([])
    assert exc.value.code == 2
    assert "--task" in capsys.readouterr().err


@pytest.mark.parametrize("args,words", [
    (["--num-updates", "0"], ["--num-updates"]),
    (["--seeds", "0"], ["--seeds"]),
    (["--test-logits", str(ROOT / "README.md")], ["--test-logits needs --train-logits"]),
    (["--train-logits", "/nonexistent/train.npz"], ["--train-logits", "/nonexistent/train.npz",
                                                    "not found"]),
])
def test_train_bad_input_is_exit_2(args, words, train_script, tmp_path, capsys):
    rc = train_script.main(["--task", "classification", "--out", str(tmp_path / "o")] + args)
    assert rc == 2
    _one_line_error(capsys, *words)
    assert not (tmp_path / "o" / "fmp2.msgpack").exists()


def test_train_with_mismatched_class_counts_is_exit_2(train_script, tmp_path, logits_npz,
                                                      capsys):
    other = tmp_path / "test30.npz"
    np.savez(other, logits=np.zeros((4, 30), np.float32), labels=np.zeros(4, np.int64))
    rc = train_script.main(["--task", "classification", "--train-logits",
                            str(logits_npz["train"]), "--test-logits", str(other),
                            "--out", str(tmp_path / "o")])
    assert rc == 2
    _one_line_error(capsys, "30 classes", "20")


def _copy_ckpt(logits_run, tmp_path):
    out, rc_train, _ = logits_run
    assert rc_train == 0
    dst = tmp_path / "ckpt"
    shutil.copytree(out / "ckpt", dst)
    return dst


def _evaluate(evaluate_script, ckpt, test_npz, tmp_path):
    argv = ["--task", "classification", "--checkpoints", str(ckpt), "--out",
            str(tmp_path / "eval")]
    if test_npz is not None:
        argv += ["--test-logits", str(test_npz)]
    return evaluate_script.main(argv)


@pytest.mark.parametrize("damage", ["no manifest", "bad json", "missing keys", "no fmp2",
                                    "fmp2 of another task", "garbage fmp2", "changed fmp2",
                                    "manifest of another task", "other seeds count"])
def test_evaluate_bad_checkpoint_folder_is_exit_2(damage, logits_run, logits_npz,
                                                  evaluate_script, tmp_path, capsys):
    ckpt = _copy_ckpt(logits_run, tmp_path)
    mpath = ckpt / "manifest.json"
    manifest = json.loads(mpath.read_text())
    words = []
    if damage == "no manifest":
        mpath.unlink()
    elif damage == "bad json":
        mpath.write_text("{not json")
    elif damage == "missing keys":
        del manifest["num_seeds"]
        mpath.write_text(json.dumps(manifest))
    elif damage == "no fmp2":
        (ckpt / "fmp2.msgpack").unlink()
    elif damage == "fmp2 of another task":
        # a consistent folder (hashes updated) whose fmp2 checkpoint says another task
        state = serialization.msgpack_restore((ckpt / "fmp2.msgpack").read_bytes())
        manifest["files"]["fmp2.msgpack"] = artifacts.save_checkpoint(
            ckpt / "fmp2.msgpack", state["params"],
            {**json.loads(state["manifest"]), "task": "reorientation"})
        mpath.write_text(json.dumps(manifest))
        words = ["reorientation"]
    elif damage == "garbage fmp2":
        (ckpt / "fmp2.msgpack").write_bytes(b"\x93garbage")
        manifest["files"]["fmp2.msgpack"] = artifacts.file_sha256(ckpt / "fmp2.msgpack")
        mpath.write_text(json.dumps(manifest))
        words = ["not a fapl-jax checkpoint"]
    elif damage == "changed fmp2":
        blob = bytearray((ckpt / "fmp2.msgpack").read_bytes())
        blob[-1] ^= 1
        (ckpt / "fmp2.msgpack").write_bytes(bytes(blob))
        words = ["sha256"]
    elif damage == "manifest of another task":
        manifest["task"] = "localization"
        mpath.write_text(json.dumps(manifest))
        words = ["localization"]
    elif damage == "other seeds count":  # params [2, ...] but the manifest says 3 seeds
        manifest["num_seeds"] = 3
        mpath.write_text(json.dumps(manifest))
    assert _evaluate(evaluate_script, ckpt, logits_npz["test"], tmp_path) == 2
    _one_line_error(capsys, str(ckpt), *words)
    assert not (tmp_path / "eval" / "results.json").exists()


def test_evaluate_folder_of_another_task_is_exit_2(evaluate_script, tmp_path, capsys):
    """A whole checkpoint folder written for another task (its own manifest and files)."""
    ckpt = tmp_path / "reorientation_ckpt"
    manifest = artifacts.make_manifest("reorientation", 0, {}, 0.0, role="fmp2", num_seeds=1,
                                       num_actions=25, source={"kind": "tables"})
    artifacts.save_checkpoint(ckpt / "fmp2.msgpack", {"w": np.zeros(3, np.float32)}, manifest)
    artifacts.save_checkpoint(ckpt / "pi0.msgpack", {"w": np.zeros(3, np.float32)}, manifest)
    artifacts.atomic_write_json(ckpt / "manifest.json", manifest)
    assert _evaluate(evaluate_script, ckpt, None, tmp_path) == 2
    _one_line_error(capsys, str(ckpt), "reorientation")


def test_evaluate_logits_checkpoint_needs_matching_test_logits(logits_run, evaluate_script,
                                                               tmp_path, capsys):
    ckpt = logits_run[0] / "ckpt"
    assert _evaluate(evaluate_script, ckpt, None, tmp_path) == 2
    _one_line_error(capsys, "--test-logits")
    other = tmp_path / "test30.npz"
    np.savez(other, logits=np.zeros((4, 30), np.float32), labels=np.zeros(4, np.int64))
    assert _evaluate(evaluate_script, ckpt, other, tmp_path) == 2
    _one_line_error(capsys, "30 classes", "20")
    bad = tmp_path / "nan.npz"
    np.savez(bad, logits=np.full((4, 20), np.nan, np.float32), labels=np.zeros(4, np.int64))
    assert _evaluate(evaluate_script, ckpt, bad, tmp_path) == 2
    _one_line_error(capsys, "NaN", str(bad))


@pytest.mark.parametrize("seeds", ["0", "-1"])
def test_evaluate_with_too_few_eval_seeds_is_exit_2(seeds, logits_run, logits_npz,
                                                    evaluate_script, tmp_path, capsys):
    """0 used to evaluate RE/LPRE over no seed and write tsr NaN with exit 0."""
    ckpt = logits_run[0] / "ckpt"
    rc = evaluate_script.main(["--task", "classification", "--checkpoints", str(ckpt),
                               "--test-logits", str(logits_npz["test"]), "--eval-seeds", seeds,
                               "--out", str(tmp_path / "eval")])
    assert rc == 2
    _one_line_error(capsys, "--eval-seeds")
    assert not (tmp_path / "eval" / "results.json").exists()


def test_train_with_zero_pi0_epochs_is_exit_2(train_script, tmp_path, capsys):
    rc = train_script.main(["--task", "classification", "--pi0-epochs", "0", "--num-updates",
                            "1", "--seeds", "1", "--out", str(tmp_path / "o")])
    assert rc == 2
    _one_line_error(capsys, "--pi0-epochs")
    assert not (tmp_path / "o" / "pi0.msgpack").exists()


def test_evaluate_digits_checkpoint_refuses_test_logits(evaluate_script, logits_npz, tmp_path,
                                                        capsys):
    rc = evaluate_script.main(["--task", "classification", "--test-logits",
                               str(logits_npz["test"]), "--out", str(tmp_path)])
    assert rc == 2
    _one_line_error(capsys, "--test-logits", "digits")
