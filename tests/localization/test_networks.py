"""Shapes and numerics through pi0 and every FA head (32 x 32 maps)."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax import dqn, episode, policies
from fapl_jax.errors import UserError
from tasks.localization import pi0, presets, task

SIZE = 32


def test_depthwise_correlation_matches_direct_sum():
    x = jax.random.normal(jax.random.PRNGKey(0), (8, 8, 3))
    k = jax.random.normal(jax.random.PRNGKey(1), (5, 5, 3))
    out = np.asarray(pi0.depthwise_correlation(x, k))
    xp = np.pad(np.asarray(x), ((2, 2), (2, 2), (0, 0)))
    ref = np.stack([[(xp[i:i + 5, j:j + 5] * np.asarray(k)).sum((0, 1)) / 5 for j in range(8)]
                    for i in range(8)])
    np.testing.assert_allclose(out, ref, atol=1e-4)


def test_narrow_matmul_and_its_gradients_match_a_dot():
    """NarrowDense's product: x @ w and both gradients to float rounding, over leading axes."""
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 50, 9))
    w = jax.random.normal(jax.random.PRNGKey(1), (9, 8))
    dy = jax.random.normal(jax.random.PRNGKey(2), (3, 50, 8))
    y, vjp = jax.vjp(task.narrow_matmul, x, w)
    y_ref, vjp_ref = jax.vjp(lambda x, w: x @ w, x, w)
    chex.assert_shape(y, (3, 50, 8))
    chex.assert_trees_all_close((y, *vjp(dy)), (y_ref, *vjp_ref(dy)), rtol=1e-5, atol=1e-5)
    layer = task.NarrowDense(8)
    params = layer.init(jax.random.PRNGKey(3), x)
    assert jax.tree_util.tree_map(jnp.shape, params) == {"params": {"kernel": (9, 8), "bias": (8,)}}
    ref = x @ params["params"]["kernel"] + params["params"]["bias"]
    chex.assert_trees_all_close(layer.apply(params, x), ref, rtol=1e-5, atol=1e-5)


def test_max_pool_gives_nn_max_pool_values_and_gradient():
    """After a relu (ties only at zero, where relu's gradient is zero anyway) the reshape max
    pool and nn.max_pool agree to the bit, forward and backward."""
    import flax.linen as nn
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 12, 4))
    ref = lambda x: nn.max_pool(jax.nn.relu(x), (2, 2), strides=(2, 2))  # noqa: E731
    new = jax.vmap(lambda x: pi0.max_pool(jax.nn.relu(x)))
    chex.assert_shape(new(x), (3, 8, 6, 4))
    np.testing.assert_array_equal(new(x), ref(x))
    grad = lambda f: jax.grad(lambda x: (f(x) ** 2).sum())(x)  # noqa: E731
    np.testing.assert_array_equal(grad(new), grad(ref))


def test_max_pool_switches_and_unpool():
    x = jax.random.normal(jax.random.PRNGKey(0), (4, 4, 2))
    y, sw = pi0.max_pool_with_switches(x)
    chex.assert_shape(y, (2, 2, 2))
    assert int(sw.sum()) == 8  # one switch per pooled value (no ties for random floats)
    up = pi0.unpool(y, sw)
    np.testing.assert_allclose(np.asarray(up).sum(), np.asarray(y).sum(), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(up)[np.asarray(sw)], np.asarray(x)[np.asarray(sw)])


def test_blurred_target_and_kl():
    poses = jnp.asarray([[0, 0], [10, 20]])
    t = pi0.blurred_target(poses, SIZE, 1.5)
    chex.assert_shape(t, (2, SIZE * SIZE))
    np.testing.assert_allclose(np.asarray(t.sum(-1)), 1.0, rtol=1e-5)
    assert int(t[1].argmax()) == 10 * SIZE + 20 and int(t[0].argmax()) == 0
    assert float(pi0.kl_loss(jnp.log(t), t)) == pytest.approx(0.0, abs=1e-5)
    assert float(pi0.kl_loss(jnp.zeros_like(t), t)) > 1.0


def test_pi0_and_fa_head_shapes_are_finite():
    _, ncfg, _ = presets.configs("tiny")
    params = pi0.init_pi0(jax.random.PRNGKey(0), ncfg, SIZE)
    grid = (jax.random.uniform(jax.random.PRNGKey(1), (SIZE, SIZE)) > 0.8).astype(jnp.float32)
    scan = (jax.random.uniform(jax.random.PRNGKey(2), (SIZE, SIZE)) > 0.9).astype(jnp.float32)
    model = pi0.Pi0(ncfg)
    logits = model.apply({"params": params}, grid, scan)
    f = model.apply({"params": params}, grid, scan, method=pi0.Pi0.features)
    chex.assert_shape(logits, (SIZE * SIZE,))
    chex.assert_shape(f, (SIZE, SIZE, ncfg.c1))
    chex.assert_tree_all_finite((logits, f))
    samples = task.make_samples(np.asarray(f, np.float16)[None].repeat(3, 0),
                                np.asarray(logits)[None].repeat(3, 0),
                                np.array([[3, 4], [10, 10], [31, 0]]))
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    spec = task.episode_spec(5, SIZE)
    variants = [(m, None) for m in task.FA_METHODS] + [("FMP-1.5", "coarse"), ("FMP-2", "bypass")]
    for method, arch in variants:
        qf = task.fa_qfunction(method, SIZE, ncfg.c1, arch)
        qp = task.init_from_pi0(qf, obs0, params["head"])(jax.random.PRNGKey(0))
        q, carry = qf.apply(qp, obs0, jnp.ones(SIZE * SIZE), jnp.array(True), qf.init_carry())
        chex.assert_shape(q, (SIZE * SIZE,))
        chex.assert_tree_all_finite((q, carry))
        # D starts as pi0's head: with an all-ones memory every head gives
        # sigmoid(log_softmax(pi0 logits) + beta0), i.e. pi0's ranking (FMP-2 "gru": within
        # its GRU's tanh distortion of it)
        want = jax.nn.sigmoid(jax.nn.log_softmax(logits) + task.Q_OFFSET)
        np.testing.assert_allclose(np.asarray(q), np.asarray(want), rtol=2e-2, atol=2e-3)
        final, rec = episode.batch_rollout(spec, policies.greedy_policy(qf), qp, samples,
                                           jax.random.PRNGKey(1))
        chex.assert_shape(rec.action, (3, spec.max_trials))
        mems, tried = episode.replay_memory(spec, jax.tree_util.tree_map(lambda x: x[0], samples),
                                            rec.action[0], rec.live[0])
        qs = dqn.unroll_q(qf, qp, obs0, mems[:5], tried[:5])
        chex.assert_shape(qs, (5, SIZE * SIZE))
        chex.assert_tree_all_finite(qs)


def test_dsom_target_is_cv2_gaussian_blur_7x7_sigma3_with_reflect101_borders():
    """Known answer: scipy's 'mirror' mode is cv2's BORDER_REFLECT_101 (cv2's default); the
    DSOM pmap blurred, min-max scaled and normalized is the BC target (corners included)."""
    from scipy.ndimage import correlate1d

    k = np.exp(-(np.arange(7) - 3.0) ** 2 / 18.0)
    k /= k.sum()
    poses = np.array([[0, 0], [2, 5], [15, 16], [31, 30]])
    got = np.asarray(pi0.dsom_target(jnp.asarray(poses), SIZE)).reshape(-1, SIZE, SIZE)
    for (r, c), t in zip(poses, got):
        img = np.zeros((SIZE, SIZE))
        img[r, c] = 255.0
        b = correlate1d(correlate1d(img, k, axis=0, mode="mirror"), k, axis=1, mode="mirror")
        b = (b - b.min()) / (b.max() - b.min())
        np.testing.assert_allclose(t, b / b.sum(), atol=1e-7)
        assert np.count_nonzero(t) <= 49
        if min(r, c, SIZE - 1 - r, SIZE - 1 - c) >= 3:  # nearer a border the mirror adds mass
            assert t[r, c] == t.max()
    # wider than the sigma-1.5 target the shipped pi0 was cloned on
    wide = np.asarray(pi0.blurred_target(jnp.asarray(poses[2:3]), SIZE, 1.5))[0]
    assert got[2].max() < wide.max()
    with pytest.raises(ValueError, match="target"):
        pi0.Pi0Config(target="cv2")


def test_legacy_configs_read_as_what_they_ran():
    """A manifest from before the options were recorded ran pi0 on the gaussian target and
    FA maps of any layout; the defaults now follow the paper."""
    old = {"bc": {"epochs": 4, "batch_size": 16, "learning_rate": 2e-3, "sigma": 1.5},
           "data": dataclasses.asdict(presets.configs("tiny")[0]),
           "net": dataclasses.asdict(presets.configs("tiny")[1])}
    del old["data"]["fa_layouts"]
    dcfg, _, bcfg = presets.from_manifest(old)
    assert (bcfg.target, dcfg.fa_layouts) == ("gaussian", "any")
    assert (pi0.Pi0Config().target, presets.configs("default")[0].fa_layouts) == ("dsom", "test")
    assert task.head_arch("FMP-1.5", {}) == "coarse" and task.DEFAULT_ARCH["FMP-1.5"] == "paper"
    assert task.head_arch("FMP-2", {}) == "bypass" and task.DEFAULT_ARCH["FMP-2"] == "gru"
    for method, bad in (("FMP-1.5", "deep"), ("FMP-2", "deep"), ("FMP-1", "gru")):
        with pytest.raises(UserError, match=f"{method} head has arch 'deep'|{method} head has arch 'gru'"):
            task.head_arch(method, {"arch": bad})


def test_no_bypass_fmp2_starts_near_pi0_and_keeps_its_state():
    """FMP-2 "gru" (L8): on features as large as pi0's (up to ~22) the first step's Q ranks
    cells like pi0's head (the GRU's tanh distortion only), its carry is [H*W, c], and a step
    with an all-ones memory keeps the state (the update gate starts closed after t = 0)."""
    c = 8
    f = 22.0 * jax.random.uniform(jax.random.PRNGKey(0), (SIZE, SIZE, c))
    obs = {"features": f, "prior": jnp.zeros(SIZE * SIZE)}
    qf = task.fa_qfunction("FMP-2", SIZE, c, "gru")
    head = task.fa_qfunction("FMP-1", SIZE, c).init(jax.random.PRNGKey(1), obs)["decoder"]["head"]
    qp = task.init_from_pi0(qf, obs, head)(jax.random.PRNGKey(2))
    q0, carry = qf.apply(qp, obs, jnp.ones(SIZE * SIZE), jnp.array(True), qf.init_carry())
    chex.assert_shape(carry, (SIZE * SIZE, c))
    fmp1 = task.fa_qfunction("FMP-1", SIZE, c)
    want, _ = fmp1.apply(task.init_from_pi0(fmp1, obs, head)(jax.random.PRNGKey(2)), obs,
                         jnp.ones(SIZE * SIZE), jnp.array(True), ())
    assert int(q0.argmax()) == int(want.argmax())
    assert float(jnp.corrcoef(q0, want)[0, 1]) > 0.999
    q1, _ = qf.apply(qp, obs, jnp.ones(SIZE * SIZE), jnp.array(False), carry)
    np.testing.assert_allclose(np.asarray(q1), np.asarray(q0), atol=0.05)
    with pytest.raises(ValueError, match="FMP-2 decoder input 'deep'"):
        task.fa_qfunction("FMP-2", SIZE, c, "deep")
