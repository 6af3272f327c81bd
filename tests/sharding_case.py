"""Run in a subprocess by test_sharding.py: every task's tiny DQN + evaluation, saved to an npz.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python tests/sharding_case.py OUT.npz [CASE ...]

For each task (classification FMP-2, reorientation FMP-1 and FMP-2, localization FMP-1 on a
16 x 16 map) it trains 2 seeds with train.py's chunked driver (`fapl_jax.training`, 2-update
chunks) and evaluates RE, SP and the trained head with `fapl_jax.evaluation.run_methods` on
32 samples; it stores every parameter leaf, the training history and every rollout array, plus
how many devices held them. Classification is also stopped after its first chunk and resumed
(``resumed:`` keys): the restored state is laid out as before and ends bit-identical.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from fapl_jax import evaluation, policies, sharding, training  # noqa: E402

N, SEEDS = 32, 2
TINY = dict(num_updates=6, episodes_per_update=8, batch_episodes=8, buffer_episodes=64,
            target_update_every=2)


def _cases(rng):
    from tasks.classification import task as cls
    from tasks.localization import task as loc
    from tasks.reorientation import task as reo

    labels = rng.integers(0, 10, N)
    yield "classification-fmp2", cls.episode_spec(10), cls.fmp2(10), cls.DEFAULT_DQN, \
        cls.make_samples(rng.normal(size=(N, 10)).astype(np.float32) + 2 * np.eye(10)[labels], labels)
    passed = rng.random((N, 25)) < 0.3
    cost = np.where(passed, rng.uniform(2, 20, (N, 25)), np.inf)
    reo_samples = reo.make_samples(rng.normal(size=(N, 25)), rng.normal(size=(N, 25, 64)), passed, cost)
    for name, qf in (("fmp1", reo.fmp1()), ("fmp2", reo.fmp2())):
        yield f"reorientation-{name}", reo.episode_spec(5.0), qf, reo.DEFAULT_DQN, reo_samples
    size, ch = 16, 4
    loc_samples = loc.make_samples(rng.normal(size=(N, size, size, ch)).astype(np.float16),
                                   rng.normal(size=(N, size * size)), rng.integers(0, size, (N, 2)))
    yield "localization-fmp1", loc.episode_spec(5, size), loc.fa_qfunction("FMP-1", size, ch), \
        loc.DEFAULT_DQN, loc_samples


DRIVER = training.DriverConfig(chunk_updates=2, checkpoint_every=1)


def _train(spec, qf, cfg, keys, samples, name, folder, **kw):
    return training.train_chunked(spec, qf, cfg, keys, samples, out=folder, name=name.split("-")[1],
                                  task=name.split("-")[0], driver=DRIVER, **kw)


def _stopped_and_resumed(spec, qf, cfg, keys, samples, name, folder):
    """Params after a Ctrl-C-like stop at the first chunk boundary and a resume."""
    def stop(done):
        raise KeyboardInterrupt

    try:
        _train(spec, qf, cfg, keys, samples, name, folder, on_chunk=stop)
    except training.TrainingStopped:
        pass
    return _train(spec, qf, cfg, keys, samples, name, folder, resume=True)[0]


def main(out: str, only: list[str]) -> None:
    rng = np.random.default_rng(0)
    arrays, devices = {}, {}
    for name, spec, qf, base, samples in _cases(rng):
        if only and name not in only:
            continue
        cfg = dataclasses.replace(base, **TINY)
        keys = jax.random.split(jax.random.PRNGKey(3), SEEDS)
        with tempfile.TemporaryDirectory() as folder:
            params, hist = _train(spec, qf, cfg, keys, samples, name, folder)
        if name == "classification-fmp2":
            with tempfile.TemporaryDirectory() as folder:
                again = _stopped_and_resumed(spec, qf, cfg, keys, samples, name, folder)
            devices[f"{name}/resumed"] = len(jax.tree_util.tree_leaves(again)[0].sharding.device_set)
            for path, leaf in jax.tree_util.tree_leaves_with_path(again):
                arrays[f"resumed:{name}[0]{jax.tree_util.keystr(path)}"] = np.asarray(leaf)
        devices[f"{name}/params"] = len(jax.tree_util.tree_leaves(params)[0].sharding.device_set)
        mesh = sharding.mesh_for(N)
        devices[f"{name}/samples"] = 1 if mesh is None else mesh.size
        methods = {"RE": evaluation.Method(policies.random_exploration(), None, False, 2),
                   "SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
                   "FA": evaluation.Method(policies.greedy_policy(qf), params, True, SEEDS)}
        rolls = evaluation.run_methods(spec, methods, samples, jax.random.PRNGKey(5))
        leaves = jax.tree_util.tree_leaves_with_path((params, hist, rolls))
        for path, leaf in leaves:
            arrays[f"{name}{jax.tree_util.keystr(path)}"] = np.asarray(leaf)
    np.savez(out, **arrays, **{f"devices:{k}": np.int32(v) for k, v in devices.items()})
    print("devices", len(jax.devices()), devices)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
