"""SP-sim: the kernel, the policy's decisions, and the bandwidth choice."""

import chex
import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import policies
from fapl_jax.episode import batch_rollout
from tasks.reorientation import sp_sim, task


def _obs(seed=0, a=25, d=8):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    return {"prior": jax.random.normal(k1, (a,)), "features": jax.random.normal(k2, (a, d))}


def test_kernel_is_one_on_itself_and_shrinks_with_the_bandwidth():
    obs = _obs()
    k = sp_sim.similarity_kernel(obs["features"], jnp.float32(0.1))
    chex.assert_shape(k, (25, 25))
    np.testing.assert_allclose(np.diag(k), 1.0, atol=1e-5)
    assert np.all((np.asarray(k) >= 0) & (np.asarray(k) <= 1.0 + 1e-5))
    k2 = sp_sim.similarity_kernel(obs["features"], jnp.float32(0.01))
    off = ~np.eye(25, dtype=bool)
    assert np.all(np.asarray(k2)[off] <= np.asarray(k)[off] + 1e-7)


def test_tiny_bandwidth_is_sp_and_a_failure_pushes_its_look_alike_down():
    obs = _obs(1)
    pol, sp = sp_sim.sp_sim_policy(), policies.sorting_policy()
    key = jax.random.PRNGKey(0)
    tried = jnp.zeros(25, bool).at[3].set(True).at[7].set(True)
    a_sim, _ = pol.select(jnp.float32(1e-4), obs, None, tried, (), key)
    a_sp, _ = sp.select(None, obs, None, tried, (), key)
    assert int(a_sim) == int(a_sp)
    # candidate 5 is SP's choice and a near copy of the failed candidate 3: SP-sim moves on
    first = int(sp.select(None, obs, None, jnp.zeros(25, bool).at[3].set(True), (), key)[0])
    feats = obs["features"].at[first].set(obs["features"][3] + 1e-3)
    tried = jnp.zeros(25, bool).at[3].set(True)
    a, _ = pol.select(jnp.float32(0.1), dict(obs, features=feats), None, tried, (), key)
    assert int(a) != first and not bool(tried[int(a)])


def test_choose_bandwidth_prefers_the_informative_kernel():
    """Candidates come in look-alike groups that pass or fail together: down-weighting the group
    of a failure must beat SP, and the chosen bandwidth must be one that does."""
    rng = np.random.default_rng(0)
    n, groups = 64, 5
    g = np.tile(np.repeat(np.arange(groups), 5), (n, 1))                 # [N, 25] group of each candidate
    centres = rng.normal(size=(n, groups, 16))
    feats = np.take_along_axis(centres, g[..., None], 1) + 0.01 * rng.normal(size=(n, 25, 16))
    good = rng.integers(groups, size=n)
    passed = g == good[:, None]
    prior = rng.normal(size=(n, 25)) + np.where(passed, 0.3, 0.0)
    cost = np.where(passed, 10.0, np.inf).astype(np.float32)
    samples = task.make_samples(prior, feats, passed, cost)
    spec = task.episode_spec(5.0)
    h, sweep = sp_sim.choose_bandwidth(spec, samples)
    sp_final, _ = batch_rollout(spec, policies.sorting_policy(), None, samples, jax.random.PRNGKey(0))
    assert sweep[str(h)]["tsr"] > float(np.mean(sp_final.passed)) + 0.1
    assert set(sweep) == {str(b) for b in sp_sim.BANDWIDTHS}
