"""--backend ray: tables identical to --backend local, a killed worker retried, a failing shard reported.

Tiny split (3 test samples, about 1 CPU-s each). The first test runs both CLIs in subprocesses
(the Ray one starts and stops its own local cluster); the others drive `generate` in this
process against one local cluster (``ray.init(num_cpus=2)``, shut down at the end).
"""

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

from tasks.reorientation.selfassess import generate as gen  # noqa: E402
from tasks.reorientation.selfassess import ray_backend  # noqa: E402
from tasks.reorientation.selfassess.tables import FIELDS, load_table  # noqa: E402

N = 3
FLAGS = ["--split", "test", "--num-samples", str(N), "--seed", "7"]
TIMED = {"cpu_seconds"}         # measured CPU time: the one field that is not a function of the flags


def _cli(args):
    return subprocess.run([sys.executable, "-m", "tasks.reorientation.generate", *args],
                          capture_output=True, text=True, timeout=1500)


def _same_table(a, b):
    """Fields whose bytes differ between tables ``a`` and ``b`` (the timing field aside)."""
    return [k for k in FIELDS if k not in TIMED and a[k].tobytes() != b[k].tobytes()]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("ray")


@pytest.fixture(scope="module")
def local_table(root):
    r = _cli(FLAGS + ["--shard-size", "1", "--out", str(root / "loc"), "--final-dir", str(root / "floc"),
                      "--cache", str(root / "cache")])
    assert r.returncode == 0, r.stderr[-2000:]
    return load_table(str(root / "floc" / "test.npz"))


@pytest.fixture(scope="module")
def cluster():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="warning")
    yield
    ray.shutdown()


def test_cli_ray_tables_identical_to_local_and_resume(root, local_table):
    common = FLAGS + ["--shard-size", "1", "--backend", "ray", "--workers", "2", "--out", str(root / "ray"),
                      "--final-dir", str(root / "fray"), "--cache", str(root / "cache")]
    first = _cli(common + ["--max-shards", "1"])                    # 1 of 3 shards, then resume on Ray
    assert first.returncode == 0, first.stderr[-2000:]
    assert sorted(f for f in os.listdir(root / "ray") if f.startswith("shard-")) == \
        ["shard-00000.npz", "shard-00000.plans.npz"]
    again = _cli(common)
    assert again.returncode == 0, again.stderr[-2000:]
    t = load_table(str(root / "fray" / "test.npz"))
    assert len(t["index"]) == N and _same_table(t, local_table) == []
    for k in range(N):                                              # shard files too, field by field
        assert _same_table(load_table(gen.shard_path(str(root / "ray"), k)),
                           load_table(gen.shard_path(str(root / "loc"), k))) == []
    import json
    run = json.load(open(root / "ray" / "run.json"))
    assert [s["backend"] for s in run["sessions"]] == ["ray", "ray"]
    assert [s["shards"] for s in run["sessions"]] == [1, 2] and run["sessions"][1]["failed_shards"] == []


def _kill_when_busy(killed: list, stop: threading.Event, cpu_s: float = 1.0):
    """SIGKILL the first of our Ray workers that has run a shard task for ``cpu_s`` CPU-seconds."""
    me = psutil.Process()
    while not stop.is_set() and not killed:
        for p in me.children(recursive=True):
            try:
                if " ".join(p.cmdline()).startswith("ray::shard_task") and sum(p.cpu_times()[:2]) > cpu_s:
                    p.kill()
                    killed.append(p.pid)
                    return
            except psutil.Error:
                pass
        time.sleep(0.05)


def test_worker_killed_mid_shard_is_retried(root, local_table, cluster):
    a = gen.parse_args(FLAGS + ["--shard-size", str(N), "--backend", "ray", "--out", str(root / "kill"),
                                "--final-dir", str(root / "fkill"), "--cache", str(root / "cache")])
    killed, stop = [], threading.Event()
    watcher = threading.Thread(target=_kill_when_busy, args=(killed, stop), daemon=True)
    watcher.start()
    try:
        run = gen.generate(a)
    finally:
        stop.set()
        watcher.join(5)
    assert killed, "no shard task was seen running long enough to kill"
    s = run["sessions"][-1]
    assert s["failed_shards"] == [] and s["shards"] == 1
    gen.merge(a, run, partial=False)
    t = load_table(str(root / "fkill" / "test.npz"))
    assert len(t["index"]) == N and _same_table(t, local_table) == []


def _fail_shard_1(init, job, counter):
    """A shard job that raises for shard 1 on every attempt (pickled by value for the workers)."""
    from tasks.reorientation.selfassess import ray_backend as rb
    if job[0] == 1:
        raise RuntimeError("injected planner failure")
    return rb.shard_task(init, job, counter)


def test_failing_shard_is_reported_and_others_kept(root, local_table, cluster, monkeypatch):
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setattr(ray_backend, "shard_task", _fail_shard_1)
    a = gen.parse_args(FLAGS + ["--shard-size", "1", "--backend", "ray", "--ray-max-retries", "1",
                                "--out", str(root / "fail"), "--final-dir", str(root / "ffail"),
                                "--cache", str(root / "cache")])
    run = gen.generate(a)
    failed = run["sessions"][-1]["failed_shards"]
    assert failed == [{"shard": 1, "start": 1, "stop": 2, "attempts": 2,
                       "error": "RuntimeError: injected planner failure"}]
    line = ray_backend.format_failure(failed[0])
    assert line.startswith("error: shard 1 (samples 1-1) failed after 2 attempts: RuntimeError: injected")
    assert sorted(f for f in os.listdir(root / "fail") if f.startswith("shard-")) == \
        ["shard-00000.npz", "shard-00000.plans.npz", "shard-00002.npz", "shard-00002.plans.npz"]
    assert gen.merge(a, run, partial=False) is None                  # incomplete: not merged ...
    gen.merge(a, run, partial=True)                                  # ... unless asked
    t = load_table(str(root / "ffail" / "test.npz"))
    kept = {k: v[[0, 2]] for k, v in local_table.items()}
    assert t["index"].tolist() == [0, 2] and _same_table(t, kept) == []


def test_bad_ray_flags_are_one_line_errors(tmp_path):
    r = _cli(FLAGS + ["--ray-address", "127.0.0.1:1", "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "--ray-address needs --backend ray" in r.stderr
    r = _cli(FLAGS + ["--backend", "ray", "--ray-max-retries", "-1", "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "--ray-max-retries" in r.stderr
    r = _cli(FLAGS + ["--backend", "ray", "--ray-address", "127.0.0.1:1", "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: --ray-address 127.0.0.1:1: nothing answers there (Connection refused); start the head with "
        "`ray start --head --port 1` or fix the address"]
    assert not (tmp_path / "o").exists()
