"""The chunked DQN driver: K updates per jitted call, curves, checkpoints, resume, Ctrl-C.

``train_chunked`` runs ``fapl_jax.dqn``'s update as a ``lax.scan`` of K updates (one compiled
call, all seeds vmapped) and loops over chunks in Python, which gives:

- a tqdm bar (updates/s, ETA) and the compile time of the first chunk reported on its own;
- ``curves.csv`` / ``curves.png`` in the run folder (see :mod:`fapl_jax.curves`): per chunk and
  seed the mean TD loss, collect success, epsilon, wall time and, every ``validate_every``
  updates, the greedy tsr on a held-out validation split;
- an atomic checkpoint of the full training state (params, target params, optimizer state,
  replay buffer, PRNG keys, update counter, curves so far) in ``resume/<head>.msgpack`` every
  ``checkpoint_every`` chunks. ``resume=True`` continues from it, bit-identical to an
  uninterrupted run. It is deleted when the head finishes;
- seeds laid out over every visible device (`fapl_jax.sharding`: keys, state and history along
  the seed axis, samples replicated); a resumed state is placed the same way, whatever device
  count wrote it;
- Ctrl-C stops at the next chunk boundary, writes that checkpoint and raises
  :class:`TrainingStopped` (one line of what was kept); a non-finite loss stops with a
  one-line UserError, keeping the last checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
from tqdm.auto import tqdm

from fapl_jax import artifacts, dqn, sharding
from fapl_jax.curves import CurveLog
from fapl_jax.episode import batch_rollout
from fapl_jax.errors import Stopped, UserError, signal_name
from fapl_jax.policies import QFunction, greedy_policy
from fapl_jax.spec import EpisodeSpec

__all__ = ["METRICS", "TrainingStopped", "DriverConfig", "train_chunked"]

METRICS = ("loss", "success", "epsilon")


class TrainingStopped(Stopped):
    """Ctrl-C or SIGTERM at a chunk boundary; ``str(exc)`` says what was kept, ``signum``
    which signal it was."""


@dataclasses.dataclass(frozen=True)
class DriverConfig:
    """How the updates are cut into chunks and how often the driver writes.

    chunk_updates: updates per jitted call (0: about 1/50 of the run).
    checkpoint_every: chunks between training-state checkpoints.
    validate_every: updates between validation tsr points (0: ten points per run), rounded
      up to whole chunks; the last chunk is always validated.
    """

    chunk_updates: int = 0
    checkpoint_every: int = 5
    validate_every: int = 0

    def chunk(self, num_updates: int) -> int:
        k = self.chunk_updates or max(1, num_updates // 50)
        return min(k, num_updates)


def _sha(tree: Any) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(tree):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


@contextlib.contextmanager
def _sigint_flag():
    """Yield ``stop()``: the signal number once Ctrl-C (SIGINT) or SIGTERM arrived, else 0.
    A second signal interrupts at once."""
    pressed: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: 0
        return

    def handler(signum, frame):
        pressed.append(signum)
        print(f"\n{signal_name(signum)}: stopping after this chunk (again to stop now)",
              file=sys.stderr)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _raise_stopped)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: pressed[0] if pressed else 0
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _raise_stopped(signum, frame):
    raise Stopped("", signum)


def _validator(spec: EpisodeSpec, qf: QFunction, validation: dict | None):
    """params [S, ...] -> greedy tsr [S] on the validation samples (None: no validation)."""
    if validation is None:
        return None
    policy = greedy_policy(qf)
    key = jax.random.PRNGKey(0)  # greedy: the key is never read

    @jax.jit
    def tsr(params, samples):
        final = jax.vmap(lambda p: batch_rollout(spec, policy, p, samples, key)[0])(params)
        return final.passed.mean(axis=-1)

    return lambda params: np.asarray(tsr(params, validation))


def _rows(name: str, start: int, hist: dict, wall: float, val: np.ndarray | None) -> list[dict]:
    """One curves row per seed for a finished chunk; hist fields [S, K]."""
    end = start + hist["loss"].shape[1]
    return [{"head": name, "update": end, "seed": s,
             "loss": float(hist["loss"][s].mean()),
             "collect_success": float(hist["success"][s].mean()),
             "epsilon": float(hist["epsilon"][s, -1]), "wall_s": round(wall, 3),
             "val_tsr": "" if val is None else float(val[s])}
            for s in range(hist["loss"].shape[0])]


def _check_finite(name: str, start: int, hist: dict, lr: float, kept: str) -> None:
    bad = ~np.isfinite(hist["loss"])
    if bad.any():
        seed, step = map(int, np.argwhere(bad)[0])
        raise UserError(f"{name}: the DQN loss became non-finite at update {start + step + 1} "
                        f"(seed {seed}); lower the learning rate (now {lr:g}) or check the "
                        f"inputs for NaN/inf; {kept}")


def train_chunked(spec: EpisodeSpec, qf: QFunction, cfg: dqn.DQNConfig, keys: jax.Array,
                  samples: dict, *, out: str | Path, name: str, task: str,
                  init_params: Callable | None = None, validation: dict | None = None,
                  resume: bool = False, driver: DriverConfig = DriverConfig(),
                  log: CurveLog | None = None,
                  on_chunk: Callable[[int], None] | None = None,
                  variant: dict | None = None) -> tuple[Any, dict]:
    """Train one FA head for all seeds; the chunked equivalent of ``vmap(make_train(...))``.

    Args:
      keys: [S] PRNG keys, one per seed; samples: training samples [N, ...] (shared).
      out: run folder (curves.csv/png, resume/<name>.msgpack); name: the head, e.g. "fmp2".
      validation: held-out samples for the greedy tsr curve (None: no validation column).
      resume: continue from ``out/resume/<name>.msgpack`` when it exists.
      on_chunk: called with the updates done after every chunk (tests, extra logging).
      variant: what else makes this run (the head's options, a reward choice: JSON values);
        a saved state is resumed only under the same.
    Returns (params [S, ...], history {loss, success, epsilon: [S, num_updates] np arrays}).
    """
    out = Path(out)
    log = log or CurveLog(out)
    path = out / "resume" / f"{name}.msgpack"
    total, k = cfg.num_updates, driver.chunk(cfg.num_updates)
    n_seeds = int(keys.shape[0])
    mesh = sharding.mesh_for(n_seeds)
    keys, samples = sharding.shard(keys, mesh), sharding.replicate(samples, mesh)
    vinit = jax.jit(jax.vmap(dqn.make_init(spec, qf, cfg, init_params), in_axes=(0, None)))
    state = sharding.shard(vinit(keys, samples), mesh)
    hist = {m: np.zeros((n_seeds, total), np.float32) for m in METRICS}
    finger = {"head": name, "config": {**dataclasses.asdict(cfg), "progress_every": None},
              "seeds": n_seeds, "chunk_updates": k, "keys": _sha(keys),
              "samples": _sha(samples)}
    if variant:
        finger["variant"] = variant
    rows, elapsed = [], 0.0
    if resume and path.is_file():
        state, hist, rows, elapsed = _load_state(path, task, state, hist, finger)
        state = sharding.shard(state, mesh)
        print(f"{name}: resuming from {path} at update {int(np.asarray(state.step)[0])}/{total}")
    elif resume:
        print(f"{name}: no training state in {path}; training from the start")
    elif path.is_file():
        print(f"{name}: ignoring the training state in {path} (pass --resume to continue it)")
    log.set_rows(name, rows)

    validate = _validator(spec, qf, None if validation is None else sharding.replicate(validation, mesh))
    val_every = driver.validate_every or max(k, total // 10)
    chunks: dict[int, Any] = {}
    done = int(np.asarray(state.step)[0])
    started, since_ckpt = time.time() - elapsed, 0

    def save(why: str) -> str:
        payload = {"state": state, "history": hist}
        manifest = artifacts.make_manifest(task, 0, finger["config"], started, role="train_state",
                                           fingerprint=finger, step=done, rows=rows)
        artifacts.save_checkpoint(path, payload, manifest)
        log.write()
        return f"{name}: {why}; kept the training state at update {done}/{total} in {path}"

    if done < total:  # compile before the bar starts, so its rate is the training's own
        chunks[min(k, total - done)] = _compile(spec, qf, cfg, min(k, total - done), state,
                                                samples, name)
    bar = tqdm(total=total, initial=done, desc=f"{name} DQN updates", unit="upd",
               file=sys.stderr, mininterval=1.0, dynamic_ncols=True)
    with bar, _sigint_flag() as stop:
        try:
            while done < total:
                size = min(k, total - done)
                if size not in chunks:
                    chunks[size] = _compile(spec, qf, cfg, size, state, samples, name)
                new_state, h = chunks[size](state, samples)
                h = {m: np.asarray(v) for m, v in h.items()}
                _check_finite(name, done, h, cfg.learning_rate,
                              f"the last checkpoint is kept in {path}" if path.is_file()
                              else "no checkpoint was written")
                # back in the layout the chunk was compiled for (a no-op when it already is)
                state = jax.block_until_ready(sharding.shard(new_state, mesh))
                for m in METRICS:
                    hist[m][:, done:done + size] = h[m]
                done += size
                last = done == total
                crossed = done // val_every > (done - size) // val_every
                val = validate(state.params) if validate and (last or crossed) else None
                rows += _rows(name, done - size, h, time.time() - started, val)
                log.set_rows(name, rows)
                log.write(png=last)
                bar.update(size)
                bar.set_postfix(loss=f"{h['loss'].mean():.4f}", success=f"{h['success'].mean():.3f}")
                since_ckpt += 1
                if on_chunk is not None:
                    on_chunk(done)
                if stop() and not last:
                    raise TrainingStopped(save(f"stopped by {signal_name(stop())}"), stop())
                if since_ckpt >= driver.checkpoint_every and not last:
                    save("checkpoint")
                    since_ckpt = 0
        except TrainingStopped:
            raise
        except KeyboardInterrupt as exc:
            signum = getattr(exc, "signum", signal.SIGINT)
            raise TrainingStopped(save("interrupted"), signum) from None
    path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        path.parent.rmdir()  # only when empty: another head's state may still be there
    print(f"{name}: {total} updates in {time.time() - started:.1f} s; curves in "
          f"{artifacts.public_path(log.csv_path)} and {artifacts.public_path(log.png_path)}")
    return state.params, hist


def _compile(spec, qf, cfg, size: int, state, samples, name: str):
    """AOT-compile a vmapped chunk of ``size`` updates; prints the compile time."""
    t0 = time.time()
    fn = jax.vmap(dqn.make_chunk(spec, qf, cfg, size), in_axes=(0, None))
    compiled = jax.jit(fn).lower(state, samples).compile()
    print(f"{name}: compiled a {size}-update chunk in {time.time() - t0:.1f} s", file=sys.stderr)
    return compiled


def _load_state(path: Path, task: str, state, hist: dict, finger: dict):
    """(state, history, curve rows, elapsed s) from a training-state checkpoint; checked."""
    again = ("rerun the same command without --resume to train this head from the start "
             "(pi0 and finished heads are kept)")
    payload, manifest = artifacts.load_checkpoint(path, {"state": state, "history": hist}, task,
                                                  hint=again)
    if manifest.get("role") != "train_state" or manifest.get("fingerprint") != finger:
        theirs = manifest.get("fingerprint") or {}
        diff = sorted(k for k in finger if theirs.get(k) != finger[k])
        raise UserError(f"--resume: {path} was made by a run with other settings ({', '.join(diff)} "
                        "differ); rerun with the original flags, or without --resume to start over")
    restored = jax.tree_util.tree_map(lambda t, x: np.asarray(x, dtype=np.asarray(t).dtype),
                                      state, payload["state"])
    return (restored, {m: np.array(payload["history"][m]) for m in METRICS},
            list(manifest.get("rows", [])), float(manifest.get("wall_time_s", 0.0)))
