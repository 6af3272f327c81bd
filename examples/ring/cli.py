"""train/evaluate of the ring task: the four functions ``--task examples.ring`` needs."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from examples.ring import task
from fapl_jax import artifacts, evaluation, training
from fapl_jax.curves import CurveLog
from tasks.commands import report, run_folder

TASK = "examples.ring"
ORDER = ["RE", "LPRE", "SP", "FMP-1", "FMP-2"]


def add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/ring", help="checkpoint folder to write")
    p.add_argument("--num-updates", type=int, help=f"DQN updates (default {task.DQN.num_updates})")


def add_evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoints", default="runs/ring", help="folder written by train.py")
    p.add_argument("--out", default="runs/ring/eval", help="folder for results.json")
    p.add_argument("--eval-seeds", type=int, default=5, help="evaluation keys for RE and LPRE")


def train(args: argparse.Namespace) -> None:
    started, out = time.time(), Path(args.out)
    cfg = task.dqn_config(args.num_updates)
    spec, samples, val = task.episode_spec(), task.make_split("train"), task.make_split("val")
    log = CurveLog(out)
    files, stats = {}, {}
    for i, (name, make) in enumerate(sorted(task.HEADS.items())):
        keys = jax.random.split(jax.random.PRNGKey(args.seed * 100 + i), args.seeds)
        print(f"training {name.upper()} by DQN: {args.seeds} seed(s), {cfg.num_updates} updates")
        params, hist = training.train_chunked(
            spec, make(), cfg, keys, samples, out=out, name=name, task=TASK, validation=val,
            resume=args.resume, driver=training.DriverConfig(chunk_updates=args.chunk_updates),
            log=log)
        stats[name] = {"final_loss": hist["loss"][:, -50:].mean(1).tolist()}
        files[f"{name}.msgpack"] = artifacts.save_checkpoint(
            out / f"{name}.msgpack", params,
            artifacts.make_manifest(TASK, args.seed, dataclasses.asdict(cfg), started, role=name))
    for name in ("curves.csv", "curves.png"):
        files[name] = artifacts.file_sha256(out / name)
    manifest = artifacts.make_manifest(TASK, args.seed, dataclasses.asdict(cfg), started,
                                       num_seeds=args.seeds, stats=stats)
    artifacts.atomic_write_json(out / "manifest.json", manifest | {"files": files})
    print(f"wrote {out}: fmp1/fmp2.msgpack, curves.csv/png, manifest.json")


def _load_heads(ckpt: Path, num_seeds: int, obs0: dict) -> dict:
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    heads = {}
    for name, make in task.HEADS.items():
        shapes = jax.eval_shape(jax.vmap(lambda k, make=make: make().init(k, obs0)), keys)
        template = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), shapes)
        heads[name] = run_folder.load_run_checkpoint(ckpt / f"{name}.msgpack", template, TASK)[0]
    return heads


def evaluate(args: argparse.Namespace) -> None:
    started, ckpt = time.time(), Path(args.checkpoints)
    manifest = run_folder.read_run_manifest(ckpt, TASK, ("num_seeds",))
    spec, samples = task.episode_spec(), task.make_split("test")
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    heads = _load_heads(ckpt, int(manifest["num_seeds"]), obs0)
    methods = {
        **evaluation.baseline_methods(args.eval_seeds),
        "FMP-1": evaluation.head_method(task.fmp1(), heads["fmp1"]),
        "FMP-2": evaluation.head_method(task.fmp2(), heads["fmp2"]),
    }
    key_roll, key_boot = jax.random.split(jax.random.PRNGKey(args.seed))
    summaries = evaluation.summarize_methods(
        evaluation.run_methods(spec, methods, samples, key_roll), key_boot)
    n = int(samples["assess"]["passed"].shape[0])
    results = report.results_document(
        TASK, "test", n, spec, summaries, ORDER,
        artifacts.make_manifest(TASK, args.seed, {"eval_seeds": args.eval_seeds}, started,
                                checkpoints=str(ckpt), trained_with=manifest))
    print(f"Ring task (examples/ring), test split: {n} samples, 24 actions, T={spec.max_trials}")
    print(report.format_table(summaries, ORDER))
    artifacts.atomic_write_json(Path(args.out) / "results.json", results)
    print(f"wrote {Path(args.out) / 'results.json'}")
