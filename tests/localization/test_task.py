"""The k x k check and memory update at borders and corners; SP vs SP-k elimination."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import episode, policies
from fapl_jax.errors import UserError
from fapl_jax.memory import init_memory, record_failure
from tasks.localization import task

SIZE = 32


def _brute_pass(action, true, k):
    r, c = divmod(int(action), SIZE)
    return max(abs(r - true[0]), abs(c - true[1])) <= k // 2


@pytest.mark.parametrize("k", [1, 5, 9, 15])
@pytest.mark.parametrize("true", [(0, 0), (0, 31), (31, 31), (31, 0), (0, 13), (17, 31), (12, 9)])
def test_assess_matches_the_formula_everywhere(k, true):
    assess = jax.jit(jax.vmap(task.make_assess(k, SIZE), in_axes=(None, 0)))
    passed, cost = assess(jnp.asarray(true, jnp.int32), jnp.arange(SIZE * SIZE))
    want = np.array([_brute_pass(a, true, k) for a in range(SIZE * SIZE)])
    np.testing.assert_array_equal(np.asarray(passed), want)
    np.testing.assert_array_equal(np.isfinite(np.asarray(cost)), want)
    # the number of passing cells is the k x k box clipped at the borders
    h = k // 2
    rows = min(true[0] + h, SIZE - 1) - max(true[0] - h, 0) + 1
    cols = min(true[1] + h, SIZE - 1) - max(true[1] - h, 0) + 1
    assert want.sum() == rows * cols


@pytest.mark.parametrize("k", [5, 15])
def test_footprint_and_memory_update_at_corners_and_borders(k):
    fp = task.make_footprint(k, SIZE, SIZE)
    h = k // 2
    for (r, c) in [(0, 0), (31, 31), (0, 16), (16, 31), (10, 10)]:
        mask = np.asarray(fp(jnp.int32(r * SIZE + c))).reshape(SIZE, SIZE)
        rr, cc = np.nonzero(mask)
        assert rr.min() == max(r - h, 0) and rr.max() == min(r + h, SIZE - 1)
        assert cc.min() == max(c - h, 0) and cc.max() == min(c + h, SIZE - 1)
        assert mask.sum() == (rr.max() - rr.min() + 1) * (cc.max() - cc.min() + 1)
        # footprint == the set of cells whose check the same true cell would pass
        passed, _ = jax.vmap(task.make_assess(k, SIZE), in_axes=(None, 0))(
            jnp.asarray([r, c]), jnp.arange(SIZE * SIZE))
        np.testing.assert_array_equal(mask.ravel(), np.asarray(passed))
    m = init_memory("binary", jnp.zeros(SIZE * SIZE))
    m = record_failure("binary", m, fp(jnp.int32(0)))
    m = record_failure("binary", m, fp(jnp.int32(SIZE * SIZE - 1)))
    m = np.asarray(m).reshape(SIZE, SIZE)
    assert (m[: h + 1, : h + 1] == 0).all() and (m[-h - 1:, -h - 1:] == 0).all()
    assert m.sum() == SIZE * SIZE - 2 * (h + 1) ** 2


def _rollouts(policy, k, n=64, seed=0):
    spec = task.episode_spec(k, SIZE)
    key = jax.random.PRNGKey(seed)
    k1, k2, k3 = jax.random.split(key, 3)
    # smooth-ish random priors so that neighbours of a failed peak score high (SP's trap)
    logits = jax.random.normal(k1, (n, SIZE, SIZE))
    logits = jax.vmap(lambda x: jax.scipy.signal.convolve2d(x, jnp.ones((5, 5)), "same"))(logits)
    samples = {"obs": {"prior": logits.reshape(n, -1), "features": jnp.zeros((n, 1))},
               "assess": jax.random.randint(k2, (n, 2), 0, SIZE)}
    final, rec = jax.jit(lambda s, kk: episode.batch_rollout(spec, policy, None, s, kk))(
        samples, k3)
    return spec, samples, final, rec


@pytest.mark.parametrize("k", [5, 9])
def test_sp_k_never_rechooses_inside_a_failed_neighbourhood(k):
    spec, samples, final, rec = _rollouts(policies.eliminating_policy(), k)
    actions, live, passed = (np.asarray(x) for x in (rec.action, rec.live, rec.passed))
    h = k // 2
    for i in range(actions.shape[0]):
        failed = [actions[i, t] for t in range(spec.max_trials) if live[i, t] and not passed[i, t]]
        for t in range(spec.max_trials):
            if not live[i, t]:
                continue
            r, c = divmod(int(actions[i, t]), SIZE)
            for f in failed:
                if f == actions[i, t]:
                    continue
                fr, fc = divmod(int(f), SIZE)
                earlier = list(actions[i, :t]).count(f) > 0
                if earlier:
                    assert max(abs(r - fr), abs(c - fc)) > h
    assert np.asarray(final.t).max() <= spec.max_trials


def test_sp_re_chooses_neighbours_and_sp_k_beats_it_on_smooth_priors():
    _, _, f_sp, rec_sp = _rollouts(policies.sorting_policy(), 5, n=256)
    _, _, f_spk, _ = _rollouts(policies.eliminating_policy(), 5, n=256)
    a = np.asarray(rec_sp.action)
    d = np.maximum(np.abs(a[:, 1] // SIZE - a[:, 0] // SIZE), np.abs(a[:, 1] % SIZE - a[:, 0] % SIZE))
    live2 = np.asarray(rec_sp.live)[:, 1]
    assert (d[live2] <= 2).mean() > 0.5  # SP's second pick is mostly a neighbour of the first
    assert float(f_spk.passed.mean()) >= float(f_sp.passed.mean())


def test_episode_spec_shapes_and_k_checks():
    spec = task.episode_spec(15, 128)
    assert spec.num_actions == 16384 and spec.memory == "binary" and spec.max_trials == 5
    fp = spec.footprint(jnp.int32(5))
    chex.assert_shape(fp, (16384,))
    for bad in (0, 4, 200):
        with pytest.raises(UserError, match="--k"):
            task.check_k(bad, 128)
