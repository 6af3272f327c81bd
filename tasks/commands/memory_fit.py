"""Fail-fast memory checks: refuse a run whose known arrays exceed the memory available now.

Like every check in `tasks.commands.checks`, each raises a one-line :class:`UserError`
(exit 2) before any compute; the line gives the estimate, its parts and the flags to lower.
"""

from __future__ import annotations

import os
from pathlib import Path

from fapl_jax.errors import UserError


def available_memory() -> int:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            if limit.isdigit():
                avail = min(avail, int(limit) - int(Path(usage_file).read_text().strip()))
        except (OSError, ValueError):
            continue
    return avail


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def fits_in_memory(need: dict[str, float], flags: str, lower: str) -> None:
    """Refuse when the arrays a run must hold (``need``: what -> bytes, a lower bound) exceed
    the memory available now; the line gives the estimate, its parts and ``flags`` to lower."""
    total, avail = sum(need.values()), available_memory()
    if total > avail:
        parts = ", ".join(f"{k} {_gib(v)}" for k, v in need.items())
        raise UserError(f"{flags}: needs at least {_gib(total)} of memory ({parts}) but "
                        f"{_gib(avail)} is available; lower {lower}")


def training_fits(args, dqn) -> None:
    """DQN training's known arrays: the per-update history (3 float32 per seed and update,
    on the host), and the replay buffers (per seed ``buffer_episodes`` episodes of T steps:
    sample int32 + action int32, live, passed, reward float32), which exist on the device
    and twice on the host while a training-state checkpoint is written."""
    seeds, updates = getattr(args, "seeds", None), getattr(args, "num_updates", None) or \
        dqn.num_updates
    if seeds is None:
        return
    t = 5
    buffer = seeds * dqn.buffer_episodes * (4 + t * (4 + 1 + 1 + 4))
    fits_in_memory({"history": 3 * 4 * seeds * updates, "replay buffers x3": 3 * buffer},
                   f"--seeds {seeds} --num-updates {updates}", "--seeds or --num-updates")


def evaluation_fits(args) -> None:
    """Evaluation's known arrays for RE and LPRE (``--eval-seeds`` rollouts of every test
    sample, the samples padded to 256): per episode its key (8 B) and its record (passed,
    trials, cost, T actions: 29 B) on the device and again on the host. The test-set size is
    not known before loading; one padded block of 256 samples is the least it can be."""
    seeds = getattr(args, "eval_seeds", None)
    if seeds is None:
        return
    per_episode = 8 + 2 * (1 + 4 + 4 + 4 * 5)
    fits_in_memory({"RE+LPRE rollouts": 2 * seeds * 256 * per_episode}, f"--eval-seeds {seeds}",
                   "--eval-seeds")
