"""``python train.py --task all [--from-scratch] --out DIR [--scale paper|smoke]``: every
artifact the paper's tables need, stage by stage, into one run folder with one manifest.

Stages (each one of the project's own commands, run as a child process with its output in
DIR/logs/<stage>.log):

- with --from-scratch: the reorientation tables of the test, train and dqn splits (`tasks.reorientation.generate`,
  sharded and resumable), the physics outcomes of the test split (`tasks.reorientation.execute
  --outcomes`: Table III's executed column); without it, the shipped tables and outcomes;
- pi0 and the heads of every task (``train.py --task NAME --resume``) at the shipped seed counts.

A stage is skipped when its output is complete (its files exist: each command writes them
last, atomically); a stopped stage continues from what its command kept (the generator's
shards, the training driver's resume state), so a kill at any moment and the same command
again give the run an uninterrupted one gives. Then ``python evaluate.py --task all
--checkpoints DIR --report`` evaluates every table from DIR and writes DIR/eval/report.md.

``--scale smoke`` runs the same stages on tiny sizes (a few samples, updates and seeds). Exit
codes: 0; 2 bad input or a missing extra (one line, before any stage runs); 1 a stage failed
(its log named); 130/143 stopped (rerun the same command to continue).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

from fapl_jax.errors import UserError

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "data"

# Sizes per scale: "paper" is the shipped data's (the task READMEs' commands), "smoke" tiny.
SCALES = {
    "paper": {"test_samples": 207, "train_samples": 3048, "dqn_samples": 3048,
              "classification": ["--seeds", "3"],
              "reorientation": ["--seeds", "5"],
              "localization": ["--k", "all", "--seeds", "5"]},
    "smoke": {"test_samples": 2, "train_samples": 32, "dqn_samples": 8,  # pi0's BC batch is 32 samples
              "classification": ["--seeds", "2", "--num-updates", "20", "--pi0-epochs", "1"],
              "reorientation": ["--seeds", "2", "--num-updates", "10", "--pi0-epochs", "1"],
              "localization": ["--preset", "tiny", "--k", "all", "--seeds", "2",
                               "--num-updates", "10", "--pi0-epochs", "1"]},
}
# What --from-scratch imports (the [tables] and [sim] extras)
SCRATCH_MODULES = {"ompl": "tables", "trimesh": "tables", "fcl": "tables", "numba": "tables",
                   "mujoco": "sim"}
MIN_FREE_BYTES = {"paper": 2 << 30, "smoke": 256 << 20}
STOP_GRACE_S = 120  # a stopped stage's time to save and exit before a second signal
PROGRESS_EVERY_S = 60  # how often a running stage's progress is shown


class Stage(NamedTuple):
    """One command: ``argv`` after the Python executable; complete when every file of
    ``outputs`` (relative to the run folder) exists."""

    name: str
    argv: tuple[str, ...]
    outputs: tuple[str, ...]


def layout(out: Path, from_scratch: bool) -> dict[str, Path]:
    """Where each artifact of the run folder is (the reorientation inputs: shipped or made)."""
    reo = out / "reorientation"
    return {"classification": out / "classification", "localization": out / "localization",
            "reorientation": reo / "checkpoints",
            "tables": reo / "tables" if from_scratch else SHIPPED / "reorientation" / "tables",
            "physics": reo / "physics" if from_scratch else SHIPPED / "reorientation" / "physics",
            "shards": reo / "shards", "cache": reo / "cache"}


def stages(out: Path, scale: str, seed: int, workers: int, from_scratch: bool) -> list[Stage]:
    """The stages of a run, in order (later ones read what earlier ones wrote)."""
    size, at = SCALES[scale], layout(out, from_scratch)
    rel = lambda p: str(p.relative_to(out))  # noqa: E731 (only paths inside the run folder)
    s = str(seed)
    out_stages = []
    if from_scratch:
        for split in ("test", "train", "dqn"):  # dqn: the FMP heads' fresh DQN tasks
            out_stages.append(Stage(
                f"reorientation-tables-{split}",
                ("-m", "tasks.reorientation.generate", "--split", split, "--num-samples",
                 str(size[f"{split}_samples"]), "--seed", s, "--workers", str(workers),
                 "--out", str(at["shards"] / split), "--cache", str(at["cache"]),
                 "--final-dir", str(at["tables"])),
                (rel(at["tables"] / f"{split}.npz"), rel(at["tables"] / f"{split}.plans.npz"))))
        out_stages.append(Stage(
            "reorientation-physics-test",
            ("-m", "tasks.reorientation.execute", "--tables", str(at["tables"]), "--split",
             "test", "--seed", s, "--workers", str(workers), "--outcomes", str(at["physics"])),
            (rel(at["physics"] / "test.outcomes.npz"),)))
    extra = {"reorientation": ["--tables", str(at["tables"])]}
    for task in ("classification", "reorientation", "localization"):
        out_stages.append(Stage(
            f"{task}-train",
            ("train.py", "--task", task, "--seed", s, "--resume", "--out", str(at[task]),
             *extra.get(task, []), *size[task]),
            (rel(at[task] / "manifest.json"),)))
    return out_stages


def evaluate_argv(checkpoints: Path, task: str) -> list[str]:
    """The flags of ``evaluate.py --task task`` that read a pipeline run folder."""
    manifest = read_manifest(checkpoints)
    at = layout(checkpoints, manifest["from_scratch"])
    argv = ["--checkpoints", str(at[task])]
    if task == "reorientation":
        argv += ["--tables", str(at["tables"]), "--physics", str(at["physics"])]
    return argv


def read_manifest(out: Path) -> dict:
    """The run folder's manifest.json (one-line UserError where it is missing or broken)."""
    path = out / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
        if manifest.get("kind") != "fapl-jax/paper-run" or "stages" not in manifest:
            raise ValueError("not a manifest of train.py --task all")
    except (OSError, ValueError) as exc:
        raise UserError(f"--checkpoints {out}: no readable run manifest ({exc}); make the run "
                        f"with `python train.py --task all --from-scratch --out {out}`")
    return manifest


def _check(args: argparse.Namespace, out: Path) -> dict:
    """Everything that can be refused before a stage runs; the manifest to continue."""
    from tasks.commands import checks

    checks.seed("--seed", args.seed)
    checks.at_least("--workers", args.workers, 1)
    checks.output_dir("--out", out, args.force)
    if args.from_scratch:
        missing = sorted({extra for mod, extra in SCRATCH_MODULES.items()
                          if importlib.util.find_spec(mod) is None})
        if missing:
            raise UserError(f"--from-scratch generates the reorientation tables and executes "
                            f"their plans: install the {', '.join(missing)} extra "
                            f"(pip install -e '.[{','.join(missing)}]'), or drop --from-scratch "
                            "to use the shipped tables")
    probe = out if out.exists() else next(p for p in out.absolute().parents if p.exists())
    free = shutil.disk_usage(probe).free
    if free < MIN_FREE_BYTES[args.scale]:
        raise UserError(f"--out {out}: {free >> 20} MiB free where it lives, a --scale "
                        f"{args.scale} run needs {MIN_FREE_BYTES[args.scale] >> 20} MiB; free "
                        "disk space or pass --out on another disk")
    want = {"kind": "fapl-jax/paper-run", "scale": args.scale, "seed": args.seed,
            "from_scratch": args.from_scratch}
    if (out / "manifest.json").is_file():
        manifest = read_manifest(out)
        other = {k: manifest.get(k) for k in want if manifest.get(k) != want[k]}
        if other:
            raise UserError(f"--out {out}: holds a run made with {other}; rerun with those "
                            "flags to continue it, or choose another --out")
        return manifest
    return {**want, "stages": {}}


_BAR = re.compile(r"([^\r\n|]*?):\s+\d+%\|[^|\r\n]*\|\s*(\d+)/(\d+) \[([\d:]+)<([\d:?]+)")


def _seconds(clock: str) -> int | None:
    """tqdm's ``[H:]MM:SS`` in seconds (None for its ``?``)."""
    if "?" in clock:
        return None
    total = 0
    for part in clock.split(":"):
        total = 60 * total + int(part)
    return total


def last_bar(log_text: str) -> tuple[str, int, int, int | None] | None:
    """The latest progress bar a stage printed: (its label, done, total, seconds left by its own
    rate; None before it has one), or None when the log has no bar yet."""
    found = None
    for found in _BAR.finditer(log_text):
        pass
    if found is None:
        return None
    desc, done, total, _, left = found.groups()
    return desc.strip(), int(done), int(total), _seconds(left)


def _show_progress(head: str, log_path: Path, started: float) -> None:
    """One line: the stage's running time and its current bar with the time that bar has left."""
    try:
        with open(log_path, "rb") as f:
            f.seek(max(0, log_path.stat().st_size - 8192))
            tail = f.read().decode(errors="replace")
    except OSError:
        return
    bar = last_bar(tail)
    where = "" if bar is None else (f"; now {bar[0] or 'a step'} {bar[1]}/{bar[2]}" + (
        "" if bar[3] is None else f", ~{bar[3] // 60} min {bar[3] % 60} s left in it"))
    print(f"{head}: {time.perf_counter() - started:.0f} s in{where}", flush=True)


def _run_stage(stage: Stage, out: Path, head: str = "") -> int:
    """The stage's command as a child process (this checkout first on its path), its output
    in out/logs/<name>.log, its current progress bar shown every `PROGRESS_EVERY_S`; Ctrl-C
    and SIGTERM reach it and it stops as it would alone."""
    log_path = out / "logs" / f"{stage.name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    with open(log_path, "ab") as log:
        child = subprocess.Popen([sys.executable, *stage.argv], cwd=REPO, env=env,
                                 stdout=log, stderr=subprocess.STDOUT)
        started = time.perf_counter()
        try:
            while True:
                try:
                    return child.wait(timeout=PROGRESS_EVERY_S)
                except subprocess.TimeoutExpired:
                    _show_progress(head or stage.name, log_path, started)
        except KeyboardInterrupt as exc:  # Ctrl-C reached the child too; SIGTERM did not
            if str(exc) == "SIGTERM":
                child.send_signal(signal.SIGTERM)
            try:  # it saves its state and exits; a loaded machine can take a minute
                child.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                child.send_signal(signal.SIGINT)
                child.wait()
            raise


def _write_manifest(out: Path, manifest: dict) -> None:
    from fapl_jax.artifacts import atomic_write_json, code_version

    atomic_write_json(out / "manifest.json", dict(manifest, code_version=code_version()))


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    manifest = _check(args, out)
    todo = stages(out, args.scale, args.seed, args.workers, args.from_scratch)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    for i, stage in enumerate(todo, 1):
        head = f"[{i}/{len(todo)}] {stage.name}"
        record = manifest["stages"].setdefault(stage.name, {})
        if all((out / o).is_file() for o in stage.outputs):
            if record.get("argv", list(stage.argv)) != list(stage.argv):
                raise UserError(f"--out {out}: its stage {stage.name} was made by "
                                f"`{' '.join(record['argv'])}`, this code runs "
                                f"`{' '.join(stage.argv)}`; choose another --out")
            print(f"{head}: complete, skipped", flush=True)
            continue
        print(f"{head}: running (log: {out / 'logs' / stage.name}.log; "
              f"{time.perf_counter() - started:.0f} s so far) ...", flush=True)
        t0 = time.perf_counter()
        code = _run_stage(stage, out, head)
        record.update(argv=list(stage.argv), exit_code=code,
                      seconds=round(record.get("seconds", 0) + time.perf_counter() - t0, 1))
        _write_manifest(out, manifest)
        if code in (130, 143):
            raise KeyboardInterrupt(stage.name)
        missing = [o for o in stage.outputs if not (out / o).is_file()]
        if code != 0 or missing:
            lines = (out / "logs" / f"{stage.name}.log").read_text(errors="replace").splitlines()
            raise StageFailed(f"stage {stage.name} failed (exit {code}"
                              f"{', wrote no ' + ', '.join(missing) if missing else ''}): "
                              f"{(lines or [''])[-1]}; see {out / 'logs' / stage.name}.log")
        print(f"{head}: done in {time.perf_counter() - t0:.0f} s", flush=True)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    _write_manifest(out, manifest)
    print(f"every stage complete in {out}; evaluate it with: python evaluate.py --task all "
          f"--checkpoints {out} --out {out / 'eval'} --report")
    return 0


class StageFailed(Exception):
    """A stage's command exited with an error (its log has the details)."""


def _parse(argv: list[str] | None) -> argparse.Namespace:
    from tasks.commands.checks import OneLineParser

    p = OneLineParser(prog="train.py --task all", description=__doc__.strip().splitlines()[0])
    p.add_argument("--task", required=True, choices=["all"])
    p.add_argument("--from-scratch", action="store_true",
                   help="also generate the reorientation tables and execute their test plans "
                        "(the [tables] and [sim] extras); else the shipped ones are used")
    p.add_argument("--out", default="runs/paper", help="the run folder (default: %(default)s)")
    p.add_argument("--scale", choices=sorted(SCALES), default="paper",
                   help="paper: the shipped sizes and seed counts; smoke: tiny sizes "
                        "(default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="every stage's --seed (default: 0)")
    p.add_argument("--workers", type=int, default=2,
                   help="processes of the table generator and the physics (default: 2)")
    p.add_argument("--force", action="store_true", help="allow --out inside data/")
    return p.parse_args(argv)


def _sigterm(signum, frame):
    raise KeyboardInterrupt("SIGTERM")


def main(argv: list[str] | None = None) -> int:
    from tasks.commands import exits

    args = _parse(argv)
    previous = signal.signal(signal.SIGTERM, _sigterm)
    try:
        return run(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exits.EXIT_USER
    except StageFailed as exc:
        print(f"error: {exc}; fix it and rerun the same command to continue", file=sys.stderr)
        return exits.EXIT_BUG
    except KeyboardInterrupt as exc:
        print(f"interrupted ({exc or 'Ctrl-C'}): the finished stages and the stopped one's "
              f"kept work are in {args.out}; rerun the same command to continue",
              file=sys.stderr)
        return 143 if str(exc) == "SIGTERM" else 130
    finally:
        signal.signal(signal.SIGTERM, previous)
