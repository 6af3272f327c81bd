"""Ctrl-C during DQN training, in a real process: the previous run stays whole, nothing invalid
is left behind, and running the command again finishes the run."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from flax import serialization

from fapl_jax import artifacts
from tasks.commands import run_folder
from tests.conftest import ROOT

FLAGS = ["--task", "classification", "--pi0-epochs", "1", "--seeds", "1"]
STARTED = re.compile(r"DQN updates:\s+\d+%\|[^|]*\|\s*[1-9]\d*/")  # a bar past update 0


def _cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "train.py"), *FLAGS, "--out", str(out), *extra]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _interrupt_once_training(cmd: list[str], cwd: Path, timeout: float = 400,
                             sig: int = signal.SIGINT) -> tuple[int, str]:
    """Start ``cmd``, send ``sig`` once its DQN bar has moved, return (exit status, stderr)."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    err = bytearray()
    reader = threading.Thread(target=lambda: [err.extend(c) for c in
                                              iter(lambda: os.read(proc.stderr.fileno(), 4096),
                                                   b"")], daemon=True)
    reader.start()
    deadline = time.time() + timeout
    while not STARTED.search(err.decode(errors="replace")):
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            pytest.fail(f"training never got going (rc {proc.poll()}): {err.decode()[-2000:]}")
        time.sleep(0.2)
    proc.send_signal(sig)
    try:
        rc = proc.wait(timeout=120)  # one chunk at most, then the checkpoint
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("Ctrl-C did not stop the training within 120 s")
    reader.join(timeout=10)
    proc.stdout.read()
    return rc, err.decode(errors="replace")


def _valid_artifacts(folder: Path) -> None:
    """Every checkpoint in ``folder`` (and below) is a whole fapl-jax checkpoint; no temp files."""
    assert not list(folder.rglob("*.tmp")), list(folder.rglob("*.tmp"))
    for path in folder.rglob("*.msgpack"):
        blob = serialization.msgpack_restore(path.read_bytes())
        assert blob["schema"] == artifacts.CHECKPOINT_SCHEMA, path


def test_ctrl_c_keeps_the_old_run_and_the_rerun_finishes(tmp_path):
    out = tmp_path / "run"
    first = subprocess.run(_cmd(out, "--num-updates", "20"), cwd=tmp_path, env=_env(),
                           capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    before = _files(out)

    again = _cmd(out, "--num-updates", "600", "--force")
    rc, err = _interrupt_once_training(again, tmp_path)
    assert rc == 130, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert f"{out} is unchanged" in last and ".run.partial" in last, last
    assert "Traceback" not in err, err[-3000:]
    assert _files(out) == before  # the complete run it was replacing is untouched
    partial = tmp_path / ".run.partial"
    _valid_artifacts(partial)
    _valid_artifacts(out)

    rerun = subprocess.run(again + ["--resume"], cwd=tmp_path, env=_env(), capture_output=True,
                           text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert not partial.exists()
    manifest = run_folder.read_run_manifest(out, "classification", ("num_actions",))
    assert manifest["config"]["num_updates"] == 600
    assert _files(out)["fmp2.msgpack"] != before["fmp2.msgpack"]
    _valid_artifacts(out)


def test_sigterm_stops_like_ctrl_c_with_exit_143_and_a_resume_hint(tmp_path):
    """What `timeout` and schedulers send: the same stop at a chunk boundary, exit 143, one
    line saying what was kept and the command that continues (--resume)."""
    out = tmp_path / "run"
    rc, err = _interrupt_once_training(_cmd(out, "--num-updates", "600"), tmp_path,
                                       sig=signal.SIGTERM)
    assert rc == 143, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("interrupted by SIGTERM: fmp2: stopped by SIGTERM; kept the "
                           "training state at update "), last
    assert f"{out} was not created" in last and "rerun the same command with --resume" in last
    partial = tmp_path / ".run.partial"
    _valid_artifacts(partial)
    assert (partial / "resume" / "fmp2.msgpack").is_file() and not out.exists()
