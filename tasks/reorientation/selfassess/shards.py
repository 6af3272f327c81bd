"""The table generator's worker and its shard files, shared by the local workers (`generate`)
and the Ray backend (`ray_backend`) so that neither imports the other.

A worker is a `ShardWorker` value built once per process (`shard_worker`) and passed to every
job: no module-level state.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

from . import feasibility as fz
from .objects import get_objects
from .planning import PlannerConfig
from .tables import plans_path, save_plans, save_table


@dataclass(frozen=True)
class ShardWorker:
    """What a process needs to compute samples: the object models, the planner settings and
    the seeds; ``tick(i)`` after sample ``i`` is finished (the parent's progress bar)."""

    objects: fz.ObjectStore
    cfg: PlannerConfig
    seed: int
    split: int
    planner_seed: int
    combos: str = "spread"      # feasibility.CANDIDATE_COMBOS
    tick: Callable[[int], None] = lambda i: None


def shard_worker(objects_dir, cache_dir, cfg_kwargs, seed, split, planner_seed, combos="spread",
                 tick: Callable[[int], None] | None = None) -> ShardWorker:
    """The worker of one process: its `feasibility.ObjectStore` (the object models, their data
    built once, grasp sets cached in ``cache_dir``), the planner settings and the seeds."""
    return ShardWorker(fz.ObjectStore(get_objects(objects_dir), cache_dir), PlannerConfig(**cfg_kwargs), seed,
                       split, planner_seed, combos, tick or (lambda i: None))


def shard_path(out: str, k: int) -> str:
    return os.path.join(out, f"shard-{k:05d}.npz")


def write_shard(path: str, table: dict, plans: dict) -> None:
    """A shard's plans, then its table (a table implies its plans); a table that cannot be
    written (a full disk) takes its plans file with it, so no half shard is left."""
    save_plans(plans_path(path), plans)
    try:
        save_table(path, table)
    except BaseException:
        if os.path.exists(plans_path(path)):
            os.unlink(plans_path(path))
        raise


def shard_samples(worker: ShardWorker, start: int, stop: int) -> list:
    """The pure job of samples ``start..stop-1``; ``worker.tick(i)`` after each."""
    samples = []
    for i in range(start, stop):
        samples.append(fz.run_sample(worker.seed, i, worker.objects, worker.cfg, worker.planner_seed,
                                     worker.split, combos=worker.combos))
        worker.tick(i)
    return samples
