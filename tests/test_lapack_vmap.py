"""The multi-seed DQN deadlock (issue 8): LAPACK under vmap must run one seed at a time.

jaxlib 0.10.x CPU: vmapping Flax's orthogonal GRU init over 3 seeds at width 1000 never
returns (two batched QR kernels hold both intra-op threads while waiting for their own queued
chunks). These tests run in a subprocess under a hard timeout so a regression fails, not hangs.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax.batching import orthogonal_init, unbatched
from tests.conftest import ROOT

HARD_TIMEOUT_S = 420

TRAIN_1000_X3 = textwrap.dedent("""
    import dataclasses, jax, numpy as np
    from fapl_jax import dqn
    from tasks.classification import task
    a, n = 1000, 64
    rng = np.random.default_rng(0)
    labels = rng.integers(0, a, n)
    logits = rng.normal(size=(n, a)).astype(np.float32) + 4.0 * np.eye(a, dtype=np.float32)[labels]
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=3, episodes_per_update=8,
                              batch_episodes=8, buffer_episodes=64)
    run = dqn.make_train(task.episode_spec(a), task.fmp2(a), cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    params, hist = jax.jit(jax.vmap(run, in_axes=(0, None)))(keys, task.make_samples(logits, labels))
    loss = np.asarray(hist["loss"])
    assert loss.shape == (3, 3) and np.isfinite(loss).all(), loss
    print("trained", loss.shape)
""")


def _run_hard_timeout(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    try:
        return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, text=True,
                              capture_output=True, timeout=HARD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"training did not finish in {HARD_TIMEOUT_S} s: the batched-LAPACK "
                    "deadlock is back (a LAPACK op under vmap not wrapped in "
                    "fapl_jax.batching.unbatched)")


def test_dqn_1000_actions_3_seeds_trains_without_deadlock():
    done = _run_hard_timeout(TRAIN_1000_X3)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "trained (3, 3)" in done.stdout


def _same(a, b) -> bool:
    return jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda x, y: bool(np.array_equal(np.asarray(x), np.asarray(y))), a, b))


@pytest.mark.parametrize("width", [8, 25])
def test_sequential_gru_init_is_bit_identical(width):
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    x = jnp.zeros(width)
    old = jax.vmap(lambda k: nn.GRUCell(features=width).init(k, x, x))(keys)
    new = jax.jit(jax.vmap(lambda k: nn.GRUCell(
        features=width, recurrent_kernel_init=orthogonal_init()).init(k, x, x)))(keys)
    assert _same(old, new)


def test_unbatched_leaves_no_batched_lapack_call_even_nested():
    f = unbatched(lambda k: jax.nn.initializers.orthogonal()(k, (6, 6)))
    keys = jax.random.split(jax.random.PRNGKey(0), 6).reshape(2, 3, 2)
    text = jax.jit(jax.vmap(jax.vmap(f))).lower(keys).as_text()
    assert "lapack_sorgqr_ffi" in text
    assert 'num_batch_dims = "0"' in text and 'num_batch_dims = "1"' not in text
    assert 'num_batch_dims = "2"' not in text
    ref = jax.vmap(jax.vmap(lambda k: jax.nn.initializers.orthogonal()(k, (6, 6))))(keys)
    np.testing.assert_array_equal(np.asarray(jax.vmap(jax.vmap(f))(keys)), np.asarray(ref))


def test_unbatched_broadcasts_unbatched_arguments():
    f = unbatched(lambda x, y: x * 2.0 + y)
    out = jax.vmap(f, in_axes=(0, None))(jnp.arange(3.0), jnp.ones(2))
    np.testing.assert_array_equal(np.asarray(out), np.arange(3.0)[:, None] * 2.0 + np.ones((3, 2)))
