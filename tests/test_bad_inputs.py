"""Bad inputs to every command, as a user would type them, each in a real process.

Each case must exit with status 2 before any compute: one line on stderr that names the
input, nothing on stdout, and the file tree (the case's own folder and the shipped data/)
exactly as it was. A few cases (`FRESH`, one per command) run as fresh interpreters, which
also shows that importing a command prints nothing; the others run in processes forked from
a server that has imported the commands once (`tests/forked_cli.py`), ~0.1 s each instead of
~2 s of imports.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import queue
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fapl_jax.errors import UserError
from tasks.commands import checks
from tests.conftest import ROOT
from tests.forked_cli import Server

DATA = ROOT / "data"
T, E = [str(ROOT / "train.py")], [str(ROOT / "evaluate.py")]
GEN = ["-m", "tasks.reorientation.generate"]
PLUGIN = "hostile_plugin"  # a task module written into each case's folder (see _setup)
PLUGIN_SOURCE = '''"""A task whose train() fails the way --mode says, for tests/test_bad_inputs.py."""
import time
from pathlib import Path

def add_train_args(p):
    p.add_argument("--out", default="runs/plugin")
    p.add_argument("--mode", default="ok")

def add_evaluate_args(p):
    p.add_argument("--out", default="runs/plugin/eval")
    p.add_argument("--checkpoints", default="runs/plugin")

def train(args):
    out = Path(args.out)
    if args.mode == "raise":
        raise RuntimeError("the plugin's own bug")
    if args.mode == "host-memory":
        import numpy as np
        np.ones(2**50, np.uint8)
    if args.mode == "xla-memory":
        import jax.numpy as jnp
        jnp.ones(2**42, jnp.uint8).block_until_ready()
    if args.mode == "sleep":
        print("sleeping", flush=True)
        time.sleep(120)
    (out / "result.txt").write_text("done\\n")

def evaluate(args):
    pass
'''


def _setup(tmp: Path) -> None:
    """What the cases point at: a regular file, an empty folder, a complete run, and
    reorientation tables that are not the ones the shipped checkpoints were trained on."""
    (tmp / "afile").write_text("not a folder\n")
    (tmp / "empty").mkdir()
    os.symlink("loop", tmp / "loop")
    shutil.copytree(DATA / "classification", tmp / "done")
    tables = tmp / "tables"
    tables.mkdir()
    manifest = json.loads((DATA / "reorientation" / "tables" / "manifest.json").read_text())
    manifest["splits"]["test"].update(sha256="0" * 64, num_samples=16)
    (tables / "manifest.json").write_text(json.dumps(manifest))
    (tables / "test.npz").write_bytes(b"16 samples of another generation")
    import numpy as np

    rng = np.random.default_rng(0)
    np.savez(tmp / "few.npz", logits=rng.normal(size=(20, 3)).astype(np.float32),
             labels=rng.integers(0, 3, 20))
    (tmp / "garbage.npz").write_bytes(b"not an npz")
    (tmp / f"{PLUGIN}.py").write_text(PLUGIN_SOURCE)
    (tmp / "broken_plugin.py").write_text("raise ImportError('needs a library it lacks')\n")
    _mixed_run(tmp / "done", tmp / "mixed")
    phys = tmp / "physics_no_dqn"  # the shipped outcomes without the dqn split's
    shutil.copytree(DATA / "reorientation" / "physics", phys)
    (phys / "dqn.outcomes.npz").unlink()
    shutil.copytree(DATA / "localization", tmp / "loc_bad_arch")  # a head variant this code lacks
    run = json.loads((tmp / "loc_bad_arch" / "manifest.json").read_text())
    run["heads"]["k15/FMP-2"]["arch"] = "deep"
    (tmp / "loc_bad_arch" / "manifest.json").write_text(json.dumps(run))


def _mixed_run(done: Path, mixed: Path) -> None:
    """A copy of the run in ``done`` whose FMP-2 records another pi0 than its pi0.msgpack, with
    every file hash in the manifest consistent: what two concurrent runs used to leave."""
    from flax import serialization

    from fapl_jax import artifacts

    shutil.copytree(done, mixed)
    blob = serialization.msgpack_restore((mixed / "fmp2.msgpack").read_bytes())
    head = json.loads(blob["manifest"])
    blob["manifest"] = json.dumps(head | {"pi0_sha256": "f" * 64})
    (mixed / "fmp2.msgpack").write_bytes(serialization.msgpack_serialize(blob))
    run = json.loads((mixed / "manifest.json").read_text())
    run["files"]["fmp2.msgpack"] = artifacts.file_sha256(mixed / "fmp2.msgpack")
    (mixed / "manifest.json").write_text(json.dumps(run))


# (id, argv with {tmp} for the case's folder, words the one-line message must contain)
CASES = [
    # classification
    ("cls-train-out-is-file", T + ["--task", "classification", "--out", "{tmp}/afile"],
     ["--out", "afile", "file"]),
    ("cls-train-out-below-file", T + ["--task", "classification", "--out", "{tmp}/afile/x"],
     ["--out", "afile", "is a file"]),
    ("cls-train-out-shipped", T + ["--task", "classification", "--out",
                                   str(DATA / "classification")], ["--out", "data/", "--force"]),
    ("cls-train-out-complete-run", T + ["--task", "classification", "--out", "{tmp}/done"],
     ["--out", "done", "complete run", "--force"]),
    ("cls-train-out-unwritable", T + ["--task", "classification", "--out", "/proc/fapl"],
     ["--out", "/proc", "not writable"]),
    ("cls-train-out-symlink-loop", T + ["--task", "classification", "--out", "{tmp}/loop"],
     ["--out", "loop", "symlink loop"]),
    ("cls-train-out-long-name", T + ["--task", "classification", "--out", "{tmp}/" + "n" * 300],
     ["--out", "300 bytes", "shorter path"]),
    ("cls-train-zero-updates", T + ["--task", "classification", "--num-updates", "0",
                                    "--out", "{tmp}/o"], ["--num-updates 0", ">= 1"]),
    ("cls-train-zero-seeds", T + ["--task", "classification", "--seeds", "0",
                                  "--out", "{tmp}/o"], ["--seeds 0", ">= 1"]),
    ("cls-train-missing-logits", T + ["--task", "classification", "--train-logits",
                                      "{tmp}/nope.npz", "--out", "{tmp}/o"],
     ["--train-logits", "nope.npz", "not found"]),
    ("cls-train-logits-is-folder", T + ["--task", "classification", "--train-logits",
                                        "{tmp}/empty", "--out", "{tmp}/o"],
     ["--train-logits", "empty", "folder"]),
    ("cls-eval-other-task", E + ["--task", "classification", "--checkpoints",
                                 str(DATA / "reorientation" / "checkpoints"), "--out", "{tmp}/o"],
     ["holds a reorientation checkpoint", "--task classification",
      "train.py --task classification"]),
    ("cls-eval-missing-folder", E + ["--task", "classification", "--checkpoints",
                                     "{tmp}/gone", "--out", "{tmp}/o"],
     ["--checkpoints", "gone", "missing"]),
    ("cls-eval-no-manifest", E + ["--task", "classification", "--checkpoints", "{tmp}/empty",
                                  "--out", "{tmp}/o"], ["--checkpoints", "empty", "manifest.json"]),
    ("cls-eval-out-is-file", E + ["--task", "classification", "--out", "{tmp}/afile"],
     ["--out", "afile", "file"]),
    ("cls-eval-out-shipped", E + ["--task", "classification", "--out",
                                  str(DATA / "classification")], ["--out", "data/", "--force"]),
    ("cls-eval-zero-eval-seeds", E + ["--task", "classification", "--eval-seeds", "0",
                                      "--out", "{tmp}/o"], ["--eval-seeds 0"]),
    ("cls-eval-missing-test-logits", E + ["--task", "classification", "--test-logits",
                                          "{tmp}/val.npz", "--out", "{tmp}/o"],
     ["--test-logits", "val.npz", "not found"]),
    ("unknown-task", T + ["--task", "juggling"], ["juggling", "classification"]),
    ("not-an-int", T + ["--task", "classification", "--seeds", "three"],
     ["--seeds", "invalid int", "--help"]),
    # reorientation
    ("reo-train-missing-tables", T + ["--task", "reorientation", "--tables", "{tmp}/gone",
                                      "--out", "{tmp}/o"], ["--tables", "gone", "missing"]),
    ("reo-train-out-shipped", T + ["--task", "reorientation", "--out",
                                   str(DATA / "reorientation" / "checkpoints")],
     ["--out", "data/", "--force"]),
    ("reo-eval-case-out-of-range", E + ["--task", "reorientation", "--case", "999", "--plot",
                                        "{tmp}/p", "--out", "{tmp}/o"], ["--case 999", "0..206"]),
    ("reo-eval-case-without-plot", E + ["--task", "reorientation", "--case", "3",
                                        "--out", "{tmp}/o"], ["--case", "--plot"]),
    ("reo-eval-plot-is-file", E + ["--task", "reorientation", "--case", "3", "--plot",
                                   "{tmp}/afile", "--out", "{tmp}/o"], ["--plot", "afile"]),
    ("reo-eval-table-mismatch", E + ["--task", "reorientation", "--tables", "{tmp}/tables",
                                     "--out", "{tmp}/o"],
     ["--tables", "tables", "16 samples", "--allow-table-mismatch"]),
    ("reo-eval-tables-without-test", E + ["--task", "reorientation", "--tables", "{tmp}/empty",
                                          "--out", "{tmp}/o"], ["--tables", "empty", "test.npz"]),
    ("reo-eval-other-task", E + ["--task", "reorientation", "--checkpoints",
                                 str(DATA / "localization"), "--out", "{tmp}/o"],
     ["holds a localization checkpoint", "train.py --task reorientation"]),
    # localization
    ("loc-eval-untrained-k", E + ["--task", "localization", "--k", "7", "--out", "{tmp}/o"],
     ["--k 7", "5,9,15"]),
    ("loc-eval-even-k", E + ["--task", "localization", "--k", "6", "--out", "{tmp}/o"],
     ["--k 6", "odd"]),
    ("loc-eval-case-out-of-range", E + ["--task", "localization", "--case", "999", "--plot",
                                        "{tmp}/p", "--out", "{tmp}/o"], ["--case 999", "0..389"]),
    ("loc-eval-missing-dsom", E + ["--task", "localization", "--dsom", "{tmp}/gone",
                                   "--out", "{tmp}/o"], ["--dsom", "gone", "missing"]),
    ("loc-eval-other-task", E + ["--task", "localization", "--checkpoints",
                                 str(DATA / "classification"), "--out", "{tmp}/o"],
     ["holds a classification checkpoint", "train.py --task localization"]),
    ("loc-train-even-k", T + ["--task", "localization", "--k", "6", "--out", "{tmp}/o"],
     ["--k 6", "odd"]),
    ("loc-train-bad-method", T + ["--task", "localization", "--methods", "FMP-3",
                                  "--out", "{tmp}/o"], ["--methods", "FMP-3"]),
    ("loc-train-out-is-file", T + ["--task", "localization", "--out", "{tmp}/afile"],
     ["--out", "afile"]),
    # the reorientation table generator
    ("gen-final-dir-shipped", GEN + ["--split", "test", "--final-dir",
                                     str(DATA / "reorientation" / "tables")],
     ["--final-dir", "data/", "--force"]),
    ("gen-final-dir-holds-split", GEN + ["--split", "test", "--final-dir", "{tmp}/tables"],
     ["--final-dir", "tables", "test split", "--force"]),
    ("gen-zero-samples", GEN + ["--split", "train", "--num-samples", "0"],
     ["--num-samples 0", ">= 1"]),
    ("gen-zero-workers", GEN + ["--split", "train", "--workers", "0"], ["--workers 0"]),
    ("gen-unknown-split", GEN + ["--split", "val"], ["--split", "'val'", "train"]),
    ("gen-out-is-file", GEN + ["--split", "test", "--out", "{tmp}/afile"], ["--out", "afile"]),
    ("gen-missing-objects", GEN + ["--split", "test", "--objects", "{tmp}/meshes"],
     ["--objects", "meshes", "missing"]),
    # numeric ranges, before any compute (issue 19)
    ("cls-train-lr-zero", T + ["--task", "classification", "--lr", "0", "--out", "{tmp}/o"],
     ["--lr 0.0", "> 0"]),
    ("cls-train-lr-nan", T + ["--task", "classification", "--lr", "nan", "--out", "{tmp}/o"],
     ["--lr nan", "finite"]),
    ("loc-train-lr-negative", T + ["--task", "localization", "--lr", "-1", "--out", "{tmp}/o"],
     ["--lr -1.0", "> 0"]),
    ("cls-train-seed-2-64", T + ["--task", "classification", "--seed", str(2**64),
                                 "--out", "{tmp}/o"], [f"--seed {2**64}", "32 bits"]),
    ("cls-eval-seed-negative", E + ["--task", "classification", "--seed", "-1",
                                    "--out", "{tmp}/o"], ["--seed -1", "0.."]),
    ("loc-train-data-seed-2-32", T + ["--task", "localization", "--data-seed", str(2**32),
                                      "--out", "{tmp}/o"], [f"--data-seed {2**32}"]),
    ("cls-train-val-fraction-1", T + ["--task", "classification", "--val-fraction", "1",
                                      "--out", "{tmp}/o"], ["--val-fraction 1.0", "[0, 1)"]),
    ("cls-train-zero-pi0-epochs", T + ["--task", "classification", "--pi0-epochs", "0",
                                       "--out", "{tmp}/o"], ["--pi0-epochs 0", ">= 1"]),
    ("empty-task", T + ["--task", "", "--out", "{tmp}/o"], ["--task is empty", "classification"]),
    # sizes that cannot fit: the estimate and the flag to lower
    ("cls-train-num-updates-1e12", T + ["--task", "classification", "--num-updates",
                                        str(10**12), "--out", "{tmp}/o"],
     ["--num-updates 1000000000000", "GiB", "history", "lower --seeds or --num-updates"]),
    ("reo-train-physics-labels-missing-split", T + ["--task", "reorientation", "--labels", "physics",
                                                     "--physics", "{tmp}/physics_no_dqn", "--out", "{tmp}/o"],
     ["no dqn outcomes", "python -m tasks.reorientation.execute", "--split dqn"]),
    ("reo-train-weight-decay", T + ["--task", "reorientation", "--weight-decay", "2", "--out", "{tmp}/o"],
     ["--weight-decay 2", "[0, 1)"]),
    ("reo-train-seeds-1e7", T + ["--task", "reorientation", "--seeds", str(10**7),
                                 "--out", "{tmp}/o"], ["--seeds 10000000", "replay buffers",
                                                       "lower --seeds"]),
    ("cls-eval-eval-seeds-1e9", E + ["--task", "classification", "--eval-seeds", str(10**9),
                                     "--out", "{tmp}/o"], ["--eval-seeds 1000000000", "GiB",
                                                           "lower --eval-seeds"]),
    # logits: fewer classes than T are refused; a bad file leaves no staging folder
    ("cls-train-logits-fewer-classes-than-T", T + ["--task", "classification", "--train-logits",
                                                   "{tmp}/few.npz", "--out", "{tmp}/o"],
     ["--train-logits", "few.npz", "3 classes", "T = 5"]),
    ("cls-eval-logits-fewer-classes-than-T", E + ["--task", "classification", "--test-logits",
                                                  "{tmp}/few.npz", "--out", "{tmp}/o"],
     ["--test-logits", "few.npz", "3 classes", "T = 5"]),
    ("cls-train-garbage-logits-no-partial", T + ["--task", "classification", "--train-logits",
                                                 "{tmp}/garbage.npz", "--out", "{tmp}/o"],
     ["--train-logits", "garbage.npz", "not a readable .npz"]),
    # heads record the pi0 they were trained against; a mixed folder is refused
    ("cls-eval-mixed-pi0", E + ["--task", "classification", "--checkpoints", "{tmp}/mixed",
                                "--out", "{tmp}/o"],
     ["fmp2.msgpack was trained against another pi0", "mixes two runs", "--force"]),
    # a head variant the manifest names and this code does not build: refused before any work
    ("loc-eval-unknown-head-arch", E + ["--task", "localization", "--checkpoints", "{tmp}/loc_bad_arch",
                                        "--out", "{tmp}/o"],
     ["FMP-2 head has arch 'deep'", "'gru', 'bypass'", "retrain"]),
    # the hint of a damaged checkpoint is a command that is accepted (--force: a complete run)
    ("cls-eval-damaged-checkpoint-hint", E + ["--task", "classification", "--checkpoints",
                                              "{tmp}/done_damaged", "--out", "{tmp}/o"],
     ["does not match the sha256", "python train.py --task classification --out",
      "done_damaged --force`"]),
    # evaluate.py --task all checks every path before it writes
    ("all-out-shipped", E + ["--task", "all", "--out", str(DATA / "all_results")],
     ["--out", "data/", "--force"]),
    ("all-out-dev-full", E + ["--task", "all", "--out", "/dev/full"], ["--out /dev/full", "file"]),
    ("all-out-is-file", E + ["--task", "all", "--out", "{tmp}/afile"], ["--out", "afile"]),
    ("all-bad-seed", E + ["--task", "all", "--seed", "x"], ["--seed", "invalid int"]),
    # plugin tasks: one line naming the task and the stage (exit 1), traceback in a log
    ("plugin-import-fails", T + ["--task", "broken_plugin", "--out", "{tmp}/o"],
     ["task broken_plugin failed while importing: ImportError: needs a library it lacks",
      "traceback in"], 1),
    ("plugin-train-raises", T + ["--task", PLUGIN, "--mode", "raise", "--out", "{tmp}/o"],
     [f"task {PLUGIN} failed while training: RuntimeError: the plugin's own bug",
      "traceback in", "--debug"], 1),
    # resource faults at run time: what ran out and the flag that sizes it (exit 3)
    ("plugin-host-memory", T + ["--task", PLUGIN, "--mode", "host-memory", "--out", "{tmp}/o"],
     ["ran out of host memory", "lower --seeds (now 3)",
      "nothing was kept"], 3),
    ("plugin-xla-memory", T + ["--task", PLUGIN, "--mode", "xla-memory", "--out", "{tmp}/o"],
     ["ran out of accelerator/XLA memory", "RESOURCE_EXHAUSTED", "lower --seeds"], 3),
]


def _tree(folder: Path) -> dict:
    """Every file below ``folder``: size, mtime and mode (what a write would change)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(folder))] = (p.is_dir(), 0 if p.is_dir() else st.st_size,
                                           0 if p.is_dir() else st.st_mtime_ns, st.st_mode)
    return out


def _env(tmp: Path) -> dict:
    """The cases' environment: the checkout and the case folder (plugin tasks) importable,
    no bytecode written (the tree must stay as it was)."""
    return dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{tmp}", JAX_PLATFORMS="cpu",
                PYTHONDONTWRITEBYTECODE="1")


# fresh interpreters: one case per command and kind of task (the rest are forked)
FRESH = {"cls-train-out-is-file", "cls-eval-out-is-file", "reo-train-missing-tables",
         "loc-train-even-k", "gen-zero-samples", "all-bad-seed", "plugin-import-fails"}


def _run(case, root: Path, servers: queue.Queue) -> dict:
    name, argv = case[:2]
    tmp = root / name
    tmp.mkdir()
    _setup(tmp)
    if name == "cls-eval-damaged-checkpoint-hint":
        shutil.copytree(tmp / "done", tmp / "done_damaged")
        (tmp / "done_damaged" / "fmp2.msgpack").write_bytes(b"half-written")
    before = _tree(tmp)
    env, argv = _env(tmp), [a.format(tmp=tmp) for a in argv]
    if name in FRESH:
        proc = subprocess.run([sys.executable, *argv], cwd=tmp, capture_output=True, text=True,
                              timeout=300, env=env)
    else:
        io = root / "_io" / name  # outside the case's folder, whose tree must not change
        io.mkdir(parents=True)
        server = servers.get()
        try:
            proc = server.run(argv, tmp, env, io)
        finally:
            servers.put(server)
    return {"proc": proc, "unchanged": _tree(tmp) == before, "tmp": tmp}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_inputs")
    shipped = _tree(DATA)
    servers = queue.Queue()
    for _ in range(2):
        servers.put(Server(_env(root)))
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
            done = dict(zip([c[0] for c in CASES],
                            pool.map(lambda c: _run(c, root, servers), CASES)))
    finally:
        while not servers.empty():
            servers.get().close()
    done["_shipped_unchanged"] = _tree(DATA) == shipped
    return done


def test_fresh_cases_name_real_cases():
    assert FRESH <= {c[0] for c in CASES}


def test_enough_cases_across_commands():
    assert len(CASES) >= 25
    argvs = [" ".join(c[1]) for c in CASES]
    for task in ("classification", "reorientation", "localization"):
        assert sum(f"--task {task}" in a for a in argvs) >= 5
    assert sum("tasks.reorientation.generate" in a for a in argvs) >= 5


def test_generator_defaults_stay_out_of_data():
    from tasks.reorientation.selfassess.generate import parse_args

    for split in ("train", "test"):
        a = parse_args(["--split", split])
        for folder in (a.out, a.final_dir):
            assert Path(folder).parts[0] == "runs", folder


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_touches_nothing(case, results):
    name, _, words = case[:3]
    rc = case[3] if len(case) > 3 else 2
    r = results[name]
    proc = r["proc"]
    err = proc.stderr.strip()
    assert proc.returncode == rc, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.stdout == "", proc.stdout  # refused before any work was announced
    for w in words:
        assert w.format(tmp=r["tmp"]) in err, (w, err)
    assert r["unchanged"], f"{name} changed files in its folder"
    assert not (r["tmp"] / "runs").exists()


def test_shipped_data_untouched(results):
    assert results["_shipped_unchanged"]


# ------------------------------------------------------- one writer per output folder

HOLD = ("import sys, time\nfrom tasks.commands.run_lock import hold\n"
        "with hold(sys.argv[1], '--out', sys.argv[2]):\n"
        "    print('held', flush=True)\n    time.sleep(120)\n")


def _holder(tmp: Path, out: Path) -> subprocess.Popen:
    """A real process holding the lock of ``out``'s staging folder (as a running train.py)."""
    from tasks.commands.staging import staging_dir

    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(staging_dir(out)), str(out)],
                            cwd=tmp, env=_env(tmp), stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_second_run_is_refused_naming_the_holder_then_a_stale_lock_is_taken_over(tmp_path):
    _setup(tmp_path)
    out = tmp_path / "done"  # a complete run being replaced (--force) by the holder
    holder = _holder(tmp_path, out)
    try:
        before = _tree(tmp_path)
        second = subprocess.run([sys.executable, *T, "--task", "classification", "--force", "--out", str(out)],
                                cwd=tmp_path, env=_env(tmp_path), capture_output=True,
                                text=True, timeout=120)
        err = second.stderr.strip()
        assert second.returncode == 2, err
        assert len(err.splitlines()) == 1 and second.stdout == "", (err, second.stdout)
        assert f"--out {out}: another run is writing it (pid {holder.pid}" in err, err
        assert "started " in err and "wait for it" in err, err
        assert _tree(tmp_path) == before  # the first run's folder and the old run untouched
    finally:
        holder.kill()
        holder.wait()
    # the holder was killed (kill -9 leaves its lock file): the next run takes it over
    took = subprocess.run([sys.executable, *T, "--task", PLUGIN, "--force", "--out", str(out)], cwd=tmp_path,
                          env=_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert took.returncode == 0, took.stderr
    assert f"taking over the stale lock of pid {holder.pid}" in took.stderr, took.stderr
    assert (out / "result.txt").read_text() == "done\n"
    assert not (out / ".lock").exists() and not (tmp_path / ".done.partial").exists()


def test_a_full_disk_is_one_line_exit_3_and_leaves_nothing_half_written(tmp_path):
    """A real 16 KiB tmpfs (in a private mount namespace): pi0's checkpoint does not fit."""
    disk = tmp_path / "disk"
    disk.mkdir()
    cmd = [*T, "--task", "classification", "--pi0-epochs", "1", "--out", str(disk / "run")]
    script = (f"mount -t tmpfs -o size=16k tmpfs {disk} || exit 99; {sys.executable} "
              + " ".join(cmd) + f"; rc=$?; echo LISTING; ls -A {disk}; exit $rc")
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs tmpfs {disk}"],
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip("no private mount namespace here (unshare -rm) for a small tmpfs")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=tmp_path,
                          env=_env(tmp_path), capture_output=True, text=True, timeout=300)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    last = err[-1]
    assert last.startswith("error: ran out of disk space (ENOSPC writing "), last
    assert f"--out {disk / 'run'}" in last and "nothing was kept" in last, last
    assert proc.stdout.split("LISTING")[-1].split() == []  # no staging folder, no temp file


# ----------------------------------------------------------------- the checks themselves

def test_output_dir_accepts_new_nested_folder_without_creating_it(tmp_path):
    path = checks.output_dir("--out", tmp_path / "a" / "b")
    assert path == tmp_path / "a" / "b" and not (tmp_path / "a").exists()
    assert os.listdir(tmp_path) == []  # the write probe is gone


def test_output_dir_inside_shipped_data_needs_force():
    with pytest.raises(UserError, match="--force"):
        checks.output_dir("--out", DATA / "new")
    assert checks.output_dir("--out", DATA / "new", force=True) == DATA / "new"
    assert not (DATA / "new").exists()


def test_complete_run_needs_force(tmp_path):
    checks.complete_run("--out", tmp_path, force=False)  # empty folder: fine
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(UserError, match="complete run"):
        checks.complete_run("--out", tmp_path, force=False)
    checks.complete_run("--out", tmp_path, force=True)


def test_together_and_case_index():
    class A:
        case, plot = 3, None

    with pytest.raises(UserError, match="--case and --plot go together"):
        checks.together(A, "--case", "--plot")
    A.plot = "p"
    checks.together(A, "--case", "--plot")
    checks.case_index(0, 1, "x")
    checks.case_index(None, 0, "x")
    with pytest.raises(UserError, match=r"--case -1: x hold 5 samples; use 0..4"):
        checks.case_index(-1, 5, "x")


def test_table_mismatch_is_refused_or_with_the_flag_a_warning(tmp_path, capsys):
    import argparse

    from tasks.reorientation import cli

    _setup(tmp_path)
    args = argparse.Namespace(tables=str(tmp_path / "tables"), checkpoints=str(
        DATA / "reorientation" / "checkpoints"), case=None, plot=None, allow_table_mismatch=False,
        labels="kinematic", physics=None)
    with pytest.raises(UserError, match="not the table"):
        cli.check_evaluate_args(args)
    args.allow_table_mismatch = True
    cli.check_evaluate_args(args)
    assert capsys.readouterr().err.startswith("warning: --tables")
    args.tables = str(DATA / "reorientation" / "tables")  # the shipped pair matches
    args.allow_table_mismatch = False
    cli.check_evaluate_args(args)


@pytest.mark.parametrize("task,flag,default", [("classification", "--num-updates", "3000"),
                                               ("localization", "--k", "15"),
                                               ("reorientation", "--pi0-epochs", "16")])
def test_task_help_lists_its_flags_with_defaults(task, flag, default):
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "--task", task, "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())
    assert flag in text and f"(default: {default}" in text.split(flag, 2)[-1][:200], text
