"""Per-process worker state of the table generator and the shard files, shared by the local pool
(`generate`) and the Ray backend (`ray_backend`) so that neither imports the other."""

from __future__ import annotations

import os

from . import feasibility as fz
from .objects import get_objects
from .planning import PlannerConfig
from .tables import plans_path, save_plans, save_table

W: dict = {}


def init_worker(objects_dir, cache_dir, cfg_kwargs, seed, split, planner_seed, ticks=None) -> None:
    """Per-process state. ``ticks``: a queue that gets one item per finished sample (the
    parent's progress bar); pool workers leave Ctrl-C to the parent, which ends the pool."""
    if ticks is not None:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
        W["tick"] = lambda: ticks.put(1)
    fz.GRASP_CACHE_DIR = cache_dir
    W.update(objects=get_objects(objects_dir), cfg=PlannerConfig(**cfg_kwargs), seed=seed, split=split,
             planner_seed=planner_seed)


def shard_path(out: str, k: int) -> str:
    return os.path.join(out, f"shard-{k:05d}.npz")


def write_shard(path: str, table: dict, plans: dict) -> None:
    """A shard's plans, then its table (a table implies its plans)."""
    save_plans(plans_path(path), plans)
    save_table(path, table)


def shard_samples(start: int, stop: int, on_sample=None) -> list:
    """The pure job of samples ``start..stop-1`` in an initialised worker; ``on_sample(i)`` after each."""
    samples = []
    for i in range(start, stop):
        samples.append(fz.run_sample(W["seed"], i, W["objects"], W["cfg"], W["planner_seed"], W["split"]))
        if on_sample is not None:
            on_sample(i)
    return samples
