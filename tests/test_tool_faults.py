"""The reorientation tools (execute, verify, fit_arm, generate, inspect, stats) under faults.

One test per class of fault, each case a real process: bad flags and paths (exit 2, one line,
nothing written, the shipped data/ untouched), a second writer into a locked folder, a full
disk (exit 3), SIGTERM to a run with worker processes (exit 143, workers reaped, one line
saying what was kept), and the pieces that enforce them (atomic writes, the worker pool, the
progress-file and outcomes checks). The bad-input cases run in processes forked from a server
that has imported the commands once (`tests/forked_cli.py`).
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fapl_jax.errors import UserError
from tests.conftest import ROOT
from tests.forked_cli import Server

DATA = ROOT / "data"
with np.load(DATA / "reorientation" / "tables" / "test.npz") as _t:
    SHIPPED_TEST_PLANS = int(_t["passed"].sum())     # one stored plan per passing candidate
REF = ROOT.parent / "shared" / "reference" / "ur5"
EXE, VER, FIT = ["-m", "tasks.reorientation.execute"], ["-m", "tasks.reorientation.verify"], \
    ["-m", "tasks.reorientation.fit_arm"]
GEN, INS, STA = ["-m", "tasks.reorientation.generate"], ["-m", "tasks.reorientation.inspect"], \
    ["-m", "tasks.reorientation.stats"]
LONG = "n" * 300


def _inputs(root: Path) -> None:
    """Read-only inputs the cases point at: a file, an empty folder, a symlink loop, UR5
    reference folders with a truncated and a 10x scaled link, an object folder with a
    truncated mesh."""
    (root / "afile").write_text("not a folder\n")
    (root / "empty").mkdir()
    os.symlink("loop", root / "loop")
    os.mkfifo(root / "pipe.json")
    for name in ("truncated", "scaled"):
        shutil.copytree(REF, root / name)
    (root / "truncated" / "base.stl").write_bytes((REF / "base.stl").read_bytes()[:5000])
    import trimesh

    mesh = trimesh.load(REF / "forearm.stl")
    mesh.apply_scale(10.0)
    mesh.export(root / "scaled" / "forearm.stl")
    (root / "objects").mkdir()
    (root / "objects" / "cup.stl").write_bytes((REF / "wrist3.stl").read_bytes()[:3000])


# (id, argv with {i} for the inputs folder and {o} for the case's own folder, words of the line,
#  extra environment)
CASES = [
    ("exe-workers-above-cpus", EXE + ["--workers", "10000"], ["--workers 10000", "CPUs"]),
    ("exe-workers-above-plans", EXE + ["--workers", "2", "--sample", "1"], ["--workers 2", "1 plans"]),
    ("exe-sample-above-plans", EXE + ["--sample", "99999"], ["--sample 99999", f"{SHIPPED_TEST_PLANS} plans"]),
    ("exe-friction-nan", EXE + ["--friction", "nan"], ["--friction", "finite"]),
    ("exe-grip-force-inf", EXE + ["--grip-force", "inf"], ["--grip-force", "finite"]),
    ("exe-sweep-force-zero", EXE + ["--sweep-friction", "0.5", "--sweep-force", "0"], ["--sweep-force"]),
    ("exe-seed-negative", EXE + ["--seed", "-1"], ["--seed -1"]),
    ("exe-json-device", EXE + ["--json", "/dev/full"], ["--json /dev/full", "character device"]),
    ("exe-json-folder", EXE + ["--json", "{i}/empty"], ["--json", "is a folder"]),
    ("exe-json-loop", EXE + ["--json", "{i}/loop"], ["--json", "symlink loop"]),
    ("exe-json-long-name", EXE + ["--json", "{o}/" + LONG], ["--json", "300 bytes"]),
    ("exe-json-below-file", EXE + ["--json", "{i}/afile/r.json"], ["--json", "afile", "is an existing file, not a folder"]),
    ("exe-render-not-png", EXE + ["--render", "{o}/r.jpg"], ["--render", ".png"]),
    ("exe-outcomes-shipped", EXE + ["--sample", "2", "--outcomes", str(DATA / "reorientation" / "physics")],
     ["--outcomes", "data/", "--force"]),
    ("exe-outcomes-is-file", EXE + ["--outcomes", "{i}/afile"], ["--outcomes", "afile"]),
    ("exe-tables-missing", EXE + ["--tables", "{o}/gone"], ["--tables", "gone", "missing"]),
    ("exe-bad-mujoco-gl", EXE + ["--sample", "1"], ["MUJOCO_GL=bogus", "egl"], {"MUJOCO_GL": "bogus"}),
    ("exe-objects-truncated", EXE + ["--objects", "{i}/objects"], ["--objects", "cup.stl", "no triangles"]),
    ("ver-sample-above-plans", VER + ["--sample", "99999"], ["--sample 99999", f"{SHIPPED_TEST_PLANS} plans"]),
    ("ver-resolution-nan", VER + ["--resolution", "nan"], ["--resolution nan", "(0, 0.05]"]),
    ("ver-meshes-truncated", VER + ["--meshes", "{i}/truncated"], ["--meshes", "base.stl", "no triangles"]),
    ("ver-meshes-scaled", VER + ["--meshes", "{i}/scaled"], ["--meshes", "forearm.stl", "metres"]),
    ("ver-json-shipped", VER + ["--json", str(DATA / "v.json")], ["--json", "data/", "--force"]),
    ("ver-seed-negative", VER + ["--seed", "-2"], ["--seed -2"]),
    ("fit-reference-truncated", FIT + ["--reference", "{i}/truncated", "--out", "{o}/c.json"],
     ["--reference", "base.stl", "no triangles"]),
    ("fit-reference-scaled", FIT + ["--reference", "{i}/scaled", "--out", "{o}/c.json"],
     ["--reference", "forearm.stl", "joint offset"]),
    ("fit-out-shipped", FIT + ["--reference", str(REF), "--out", str(DATA / "reorientation" / "arm_capsules.json")],
     ["--out", "arm_capsules.json", "--force"]),
    ("fit-out-fifo", FIT + ["--reference", str(REF), "--out", "{i}/pipe.json"], ["--out", "pipe.json", "a FIFO"]),
    ("fit-reference-missing", FIT + ["--reference", "{o}/gone"], ["--reference", "gone", "missing"]),
    ("gen-workers-above-cpus", GEN + ["--split", "test", "--workers", "64", "--out", "{o}/s"], ["--workers 64", "CPUs"]),
    ("gen-workers-above-shards", GEN + ["--split", "test", "--num-samples", "8", "--workers", "2", "--out", "{o}/s"],
     ["--workers 2", "1 shards"]),
    ("gen-seed-negative", GEN + ["--split", "test", "--seed", "-1", "--out", "{o}/s"], ["--seed -1"]),
    ("gen-out-loop", GEN + ["--split", "test", "--out", "{i}/loop"], ["--out", "symlink loop"]),
    ("gen-objects-truncated", GEN + ["--split", "test", "--objects", "{i}/objects", "--out", "{o}/s"],
     ["--objects", "cup.stl", "no triangles"]),
    ("ins-png-shipped", INS + ["--png", str(DATA / "x.png")], ["--png", "data/", "--force"]),
    ("ins-candidate-out-of-range", INS + ["--candidate", "30"], ["--candidate 30", "0..24"]),
    ("ins-animate-not-an-image", INS + ["--animate", "{o}/a.txt"], ["--animate", ".gif"]),
    ("ins-sample-out-of-range", INS + ["--sample", "9999"], ["--sample 9999", "0..206"]),
    ("sta-tables-missing", STA + ["--tables", "{o}/gone"], ["--tables", "gone", "missing"]),
    ("sta-seed-negative", STA + ["--seed", "-1"], ["--seed -1"]),
]


def _tree(folder: Path) -> dict:
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(folder))] = (p.is_dir(), st.st_size, st.st_mtime_ns, st.st_mode)
    return out


def _env(extra: dict | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", PYTHONDONTWRITEBYTECODE="1")
    env.pop("MUJOCO_GL", None)
    return env | (extra or {})


def _run(case, root: Path, servers: queue.Queue) -> dict:
    name, argv, _, *extra = case
    own = root / name
    own.mkdir()
    argv = [a.format(i=root / "_inputs", o=own) for a in argv]
    io = root / "_io" / name
    io.mkdir(parents=True)
    before = _tree(root / "_inputs"), _tree(own)
    server = servers.get()
    try:
        proc = server.run(argv, ROOT, _env(extra[0] if extra else None), io)   # the defaults read data/
    finally:
        servers.put(server)
    return {"proc": proc, "unchanged": (_tree(root / "_inputs"), _tree(own)) == before}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    if not REF.is_dir():    # a clone without the shared reference folder beside it
        pytest.skip(f"UR5 reference meshes not at {REF}")
    root = tmp_path_factory.mktemp("tool_faults")
    (root / "_inputs").mkdir()
    _inputs(root / "_inputs")
    shipped = _tree(DATA)
    servers = queue.Queue()
    tools = ",".join(f"tasks.reorientation.{m}" for m in ("physics.cli", "physics.batch", "selfassess.verify",
                                                          "selfassess.inspect", "selfassess.stats", "selfassess.mesh_input",
                                                          "selfassess.objects"))
    for _ in range(2):
        servers.put(Server(_env({"FORKED_CLI_PRELOAD": tools + ",mujoco,trimesh,matplotlib.pyplot"})))
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
            done = dict(zip([c[0] for c in CASES], pool.map(lambda c: _run(c, root, servers), CASES)))
    finally:
        while not servers.empty():
            servers.get().close()
    done["_shipped_unchanged"] = _tree(DATA) == shipped
    return done


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, results):
    proc = results[case[0]]["proc"]
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-1500:], proc.stderr[-1500:])
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert proc.stdout == "", proc.stdout
    for w in case[2]:
        assert w in err, (w, err)
    assert results[case[0]]["unchanged"], f"{case[0]} changed files"


def test_every_tool_has_cases_and_data_is_untouched(results):
    for tool in ("execute", "verify", "fit_arm", "generate", "inspect", "stats"):
        assert sum(f"tasks.reorientation.{tool}" in " ".join(c[1]) for c in CASES) >= 2, tool
    assert results["_shipped_unchanged"]
    status = subprocess.run(["git", "status", "--porcelain", "data"], cwd=ROOT, capture_output=True, text=True)
    assert status.returncode != 0 or status.stdout == "", status.stdout


def test_fit_arm_defaults_stay_out_of_data():
    from tasks.reorientation import fit_arm

    a = fit_arm.parse([])
    assert Path(a.out).parts[0] == "runs" and not a.force


# ------------------------------------------------------------- one writer per output folder

HOLD = ("import sys, time\nfrom tasks.commands.run_lock import hold\n"
        "with hold(sys.argv[1], sys.argv[2], sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(120)\n")


@pytest.mark.parametrize("argv,flag", [(EXE + ["--sample", "1", "--outcomes"], "--outcomes"),
                                        (GEN + ["--split", "test", "--no-merge", "--out"], "--out")])
def test_a_second_writer_is_refused_naming_the_first(tmp_path, argv, flag):
    folder = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), flag], cwd=ROOT, env=_env(),
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        proc = subprocess.run([sys.executable, *argv, str(folder)], cwd=ROOT, env=_env(),
                              capture_output=True, text=True, timeout=300)
    finally:
        holder.kill()
        holder.wait()
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-1500:]
    assert err[-1].startswith(f"error: {flag} {folder}: another run is writing it (pid {holder.pid}"), err
    assert sorted(p.name for p in folder.iterdir()) == [".lock"]


# ------------------------------------------------------------------------ resources, signals

def test_a_full_disk_is_one_line_exit_3(tmp_path):
    """A real 64 KiB tmpfs (a private mount namespace), filled before execute writes its report."""
    disk = tmp_path / "disk"
    disk.mkdir()
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs tmpfs {disk}"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("no private mount namespace here (unshare -rm) for a small tmpfs")
    cmd = f"{sys.executable} -m tasks.reorientation.execute --sample 1 --json {disk}/r.json"
    script = (f"mount -t tmpfs -o size=64k tmpfs {disk} || exit 99; head -c 100000 /dev/zero > {disk}/fill; "
              f"{cmd}; rc=$?; echo LISTING; ls -A {disk}; exit $rc")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=ROOT, env=_env(), capture_output=True,
                          text=True, timeout=300)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 3, proc.stderr[-1500:]
    assert "Traceback" not in proc.stderr
    assert last.startswith("error: ran out of disk space (ENOSPC writing ") and "r.json" in last, last
    assert "--json" in last and "nothing was kept" in last, last
    assert proc.stdout.split("LISTING")[-1].split() == ["fill"]  # no half-written report, no temp file


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_sigterm_stops_and_reaps_the_workers_and_says_what_was_kept(tmp_path):
    out = tmp_path / "phys"
    proc = subprocess.Popen([sys.executable, *EXE, "--sample", "40", "--workers", "2", "--outcomes", str(out)],
                            cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    workers = set()
    while time.time() < deadline and len(workers) < 2:   # the pool's 2 workers (and a resource tracker)
        workers = {p for p in _children(proc.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()} \
            if proc.poll() is None else workers
        time.sleep(0.2)
    assert len(workers) == 2, "the two workers did not start"
    everyone = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "executing" not in ln]
    assert proc.returncode == 143, err[-1500:]
    assert lines[-1].startswith("interrupted by SIGTERM: ") and "rerun the same command" in lines[-1], lines[-1]
    assert "Traceback" not in err
    time.sleep(1)
    assert not [p for p in everyone if _alive(p)], "workers outlived the command"
    assert (out / ".test.progress.jsonl").is_file() and not (out / ".lock").exists()


# ------------------------------------------------------------------ the pieces that enforce them

def test_atomic_write_refuses_what_is_not_a_regular_file(tmp_path):
    from fapl_jax import files

    os.mkfifo(tmp_path / "fifo")
    os.symlink("loop", tmp_path / "loop")
    (tmp_path / "dir").mkdir()
    for name, kind in (("fifo", "a FIFO"), ("loop", "symlink loop"), ("dir", "a folder")):
        with pytest.raises(UserError, match=kind):
            files.atomic_write_bytes(tmp_path / name, b"x")
    with pytest.raises(UserError, match="character device"):
        files.check_target("/dev/full")
    (tmp_path / "real").write_bytes(b"old")
    os.symlink("real", tmp_path / "link")
    files.atomic_write_bytes(tmp_path / "link", b"new")   # a link to a file: replaced by the file
    assert (tmp_path / "link").read_bytes() == b"new" and not (tmp_path / "link").is_symlink()
    files.atomic_write_bytes(tmp_path / ("l" * 250), b"long")   # the temp name stays within NAME_MAX
    assert sorted(os.listdir(tmp_path)) == sorted(["fifo", "loop", "dir", "real", "link", "l" * 250])
    import hashlib
    assert files.file_sha256(tmp_path / "link") == hashlib.sha256(b"new").hexdigest()
    assert (tmp_path / "real").read_bytes() == b"old"


def test_worker_pool_state_errors_deaths_and_reaping():
    from tasks.commands import workers as wk
    from tests.fault_jobs import job, state

    with wk.start(2, state, (), job) as pool:
        got = dict(pool.map_unordered([0.01, 0.02, 0.01]))
        assert sorted(got) == [0, 1, 2] and {pid for pid, _ in got.values()} <= {p.pid for p in pool.procs}
        procs = list(pool.procs)
    assert all(p.exitcode is not None for p in procs)   # stopped and reaped on the way out
    with wk.start(2, state, (), job) as pool, pytest.raises(OSError) as exc:
        list(pool.map_unordered(["raise"]))
    assert exc.value.errno == 28   # the original exception: a full disk still exits 3
    with wk.start(2, state, (), job) as pool, pytest.raises(wk.WorkerDied, match="status 9"):
        list(pool.map_unordered(["die", 30]))
    assert list(wk.start(1, state, (), job).map_unordered([0])) == [(0, (os.getpid(), 0))]


def _outcome(plan: int) -> dict:
    return {"plan": plan, "sample": 0, "candidate": 1, "object_id": 2, "object": "cube", "success": True,
            "reason": "success", "event": None, "grasps": [], "planned_palm_clearance_m": [0.01, 0.02],
            "sim_seconds": 1.0, "cpu_seconds": 0.5}


@pytest.mark.parametrize("bad,words", [
    ({"plan": 1}, "no field 'sample'"),
    (dict(_outcome(1), success="yes"), "field 'success'"),
    (dict(_outcome(1), reason="exploded"), "reason 'exploded'"),
    (dict(_outcome(1), reason="off_target"), "contradicts"),
    (dict(_outcome(7)), "plan 7 is not one of"),
    ([1, 2], "not an outcome object"),
])
def test_progress_lines_are_checked_field_by_field(tmp_path, bad, words):
    from tasks.reorientation.physics import batch

    header = {"split": "test", "plans": "abc"}
    path = tmp_path / "p.jsonl"
    lines = [{"header": header}, _outcome(0), bad, _outcome(2)]
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    with pytest.raises(UserError, match="line 3 is not an outcome of this run") as exc:
        batch.read_progress(str(path), header, [0, 1, 2])
    assert words in str(exc.value) and "delete" in str(exc.value)
    path.write_text("".join(json.dumps(x) + "\n" for x in lines[:2]) + '{"plan": 1, "sa')   # a torn tail
    assert list(batch.read_progress(str(path), header, [0, 1, 2])) == [0]


def test_a_partial_outcomes_file_is_refused_and_the_kinematic_evaluation_notes_it(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(ROOT / "tests" / "reorientation"))
    import argparse

    import synthetic_tables

    from tasks.reorientation import cli
    from tasks.reorientation.physics import labels

    tables = synthetic_tables.write_folder(str(tmp_path / "tables"), 24, 12)
    folder = synthetic_tables.write_outcomes(str(tmp_path / "phys"), tables)
    npz = Path(folder) / "test.outcomes.npz"
    with np.load(npz) as z:
        arrays = dict(z)
    arrays["executed"][0] = arrays["success"][0] = False
    np.savez_compressed(npz, **arrays)
    manifest = json.loads((Path(folder) / "manifest.json").read_text())
    from fapl_jax.files import file_sha256
    manifest["splits"]["test"]["sha256"] = file_sha256(npz)
    (Path(folder) / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="a partial run"):
        labels.load_outcomes(folder, "test", tables)
    monkeypatch.setattr(labels, "PHYSICS", folder)    # the default folder, as the shipped one
    args = argparse.Namespace(labels="kinematic", physics=None, tables=tables)
    assert cli._executed(args, {}, {}) is None
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("note: no executed column") and "partial run" in out[0]


def test_manifests_name_folders_relative_to_the_checkout():
    from tasks.commands.tool import checkout_relative, command_line

    inside = str(ROOT / "runs" / "physics_train")
    assert checkout_relative(inside) == os.path.join("runs", "physics_train")
    assert checkout_relative("/tmp/elsewhere") == "/tmp/elsewhere"
    line = command_line("python -m x", ["--outcomes", inside, "--split", "train", f"--json={inside}/r.json"],
                        ("--outcomes", "--json"))
    assert line == "python -m x --outcomes runs/physics_train --split train --json=runs/physics_train/r.json"


def test_mujoco_warnings_go_to_stderr_not_to_a_log_file(tmp_path, monkeypatch, capfd):
    mujoco = pytest.importorskip("mujoco")
    from tasks.reorientation.physics import batch

    monkeypatch.chdir(tmp_path)
    batch.worker_state()
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='.1'/></body>"
                                           "</worldbody></mujoco>")
    data = mujoco.MjData(model)
    data.qpos[0] = np.nan
    mujoco.mj_step(model, data)
    assert "warning: MuJoCo: Nan" in capfd.readouterr().err
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("exc,code,words", [
    (UserError("--x 1: bad"), 2, "error: --x 1: bad"),
    (OSError(28, "No space left on device", "/o/r.json"), 3, "ran out of disk space (ENOSPC writing /o/r.json)"),
    (PermissionError(13, "Permission denied", "/o/r.json"), 2, "cannot write /o/r.json: Permission denied"),
    (RuntimeError("a bug"), 1, "failed: RuntimeError: a bug (traceback in "),
])
def test_run_tool_maps_each_fault_to_its_exit_code(exc, code, words, capsys):
    from fapl_jax.errors import Stopped
    from tasks.commands.tool import run_tool

    def body():
        raise exc

    assert run_tool("tool", body, kept=lambda: "KEPT") == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    if isinstance(exc, OSError):   # a fault at run time also says what was kept
        assert err[0].endswith("; KEPT"), err

    def stopped():
        raise Stopped("", signal.SIGTERM)

    assert run_tool("tool", stopped, kept=lambda: "KEPT") == 143
    assert capsys.readouterr().err.strip() == "interrupted by SIGTERM: KEPT"
