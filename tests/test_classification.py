"""Classification task pieces: digits splits, logits files, samples, FMP heads, pi0."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fapl_jax.errors import UserError
from tasks.classification import data, pi0, task


@pytest.fixture(scope="module")
def splits():
    return data.load_digits_splits()


def test_digits_split_sizes_dtypes_and_partition(splits):
    from sklearn.datasets import load_digits

    assert set(splits) == {"pi0", "fa", "test"}
    sizes = {k: len(v[1]) for k, v in splits.items()}
    assert sizes == {"pi0": 898, "fa": 449, "test": 450}
    for x, y in splits.values():
        chex.assert_shape(x, (len(y), 8, 8, 1))
        assert x.dtype == np.float32 and y.dtype == np.int32
        assert x.min() >= 0.0 and x.max() <= 1.0
        assert y.min() >= 0 and y.max() <= 9
    # the three splits partition the 1797 images (as a multiset of (image, label) rows)
    digits = load_digits()
    full = np.concatenate([(digits.images / 16.0).reshape(-1, 64),
                           digits.target[:, None]], axis=1).astype(np.float32)
    parts = np.concatenate([np.concatenate([x.reshape(-1, 64), y[:, None]], axis=1)
                            for x, y in splits.values()])
    np.testing.assert_array_equal(np.unique(full, axis=0, return_counts=True)[1],
                                  np.unique(parts, axis=0, return_counts=True)[1])
    np.testing.assert_array_equal(np.unique(full, axis=0), np.unique(parts, axis=0))


def test_digits_splits_are_stratified(splits):
    overall = np.bincount(np.concatenate([y for _, y in splits.values()]), minlength=10)
    for name, (_, y) in splits.items():
        counts = np.bincount(y, minlength=10)
        expected = overall * len(y) / overall.sum()
        assert np.abs(counts - expected).max() <= 1.5, (name, counts, expected)


def test_digits_splits_are_deterministic(splits):
    again = data.load_digits_splits()
    for k in splits:
        np.testing.assert_array_equal(again[k][0], splits[k][0])
        np.testing.assert_array_equal(again[k][1], splits[k][1])


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_load_logits_file_ok_and_casts(tmp_path):
    path = _write(tmp_path / "ok.npz", logits=np.random.default_rng(0).normal(size=(7, 4)),
                  labels=np.array([0, 1, 2, 3, 0, 1, 2], np.int64), extra=np.zeros(2))
    logits, labels = data.load_logits_file(path, "--train-logits")
    chex.assert_shape([logits, labels], [(7, 4), (7,)])
    assert logits.dtype == np.float32 and labels.dtype == np.int32
    np.testing.assert_array_equal(labels, [0, 1, 2, 3, 0, 1, 2])


GOOD_LOGITS = np.zeros((5, 3), np.float32)
GOOD_LABELS = np.array([0, 1, 2, 0, 1], np.int32)
NAN_LOGITS = GOOD_LOGITS.copy()
NAN_LOGITS[2, 1] = np.nan
INF_LOGITS = GOOD_LOGITS.copy()
INF_LOGITS[0, 0] = -np.inf
BAD_FILES = {
    "missing logits": ({"labels": GOOD_LABELS}, "missing"),
    "missing labels": ({"logits": GOOD_LOGITS}, "missing"),
    "logits 1-D": ({"logits": np.zeros(5, np.float32), "labels": GOOD_LABELS}, "shape"),
    "logits 3-D": ({"logits": np.zeros((5, 3, 1), np.float32), "labels": GOOD_LABELS}, "shape"),
    "one class": ({"logits": np.zeros((5, 1), np.float32), "labels": np.zeros(5, int)}, "C>=2"),
    "int logits": ({"logits": np.zeros((5, 3), np.int32), "labels": GOOD_LABELS}, "dtype"),
    "labels wrong length": ({"logits": GOOD_LOGITS, "labels": GOOD_LABELS[:4]}, "labels"),
    "labels 2-D": ({"logits": GOOD_LOGITS, "labels": GOOD_LABELS[:, None]}, "labels"),
    "float labels": ({"logits": GOOD_LOGITS, "labels": GOOD_LABELS.astype(float)}, "int"),
    "label too large": ({"logits": GOOD_LOGITS, "labels": np.array([0, 1, 3, 0, 1])}, "[0, 2]"),
    "negative label": ({"logits": GOOD_LOGITS, "labels": np.array([0, -1, 2, 0, 1])}, "[0, 2]"),
    "NaN": ({"logits": NAN_LOGITS, "labels": GOOD_LABELS}, "NaN"),
    "inf": ({"logits": INF_LOGITS, "labels": GOOD_LABELS}, "inf"),
    "object array": ({"logits": np.array([None] * 5, object), "labels": GOOD_LABELS}, "npz"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_load_logits_file_errors(tmp_path, case):
    arrays, word = BAD_FILES[case]
    path = _write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(UserError) as exc:
        data.load_logits_file(path, "--test-logits")
    msg = str(exc.value)
    assert "\n" not in msg and "--test-logits" in msg and str(path) in msg, msg
    assert word in msg, msg


def test_load_logits_file_missing_and_garbage(tmp_path):
    with pytest.raises(UserError, match="file not found") as exc:
        data.load_logits_file(tmp_path / "none.npz", "--train-logits")
    assert str(tmp_path / "none.npz") in str(exc.value)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00not a zip file" * 10)
    with pytest.raises(UserError, match="not a readable .npz") as exc:
        data.load_logits_file(garbage, "--train-logits")
    assert "\n" not in str(exc.value) and str(garbage) in str(exc.value)


def test_make_samples_shapes_dtypes_and_values():
    logits = np.array([[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]], np.float64)
    s = task.make_samples(logits, np.array([2, 0]))
    chex.assert_shape([s["obs"]["prior"], s["obs"]["features"], s["assess"]["passed"]], (2, 3))
    chex.assert_type([s["obs"]["prior"], s["obs"]["features"], s["assess"]["passed"]],
                     [jnp.float32, jnp.float32, bool])
    assert set(s["assess"]) == {"passed"}  # pass/fail: table_assess needs no cost
    np.testing.assert_allclose(s["obs"]["features"].sum(1), [1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(s["obs"]["features"][1], np.full(3, 1 / 3), rtol=1e-6)
    np.testing.assert_array_equal(s["assess"]["passed"], [[False, False, True],
                                                          [True, False, False]])


def test_fmp_heads_shapes():
    a = 7
    s = task.make_samples(np.random.default_rng(1).normal(size=(3, a)), np.array([0, 1, 2]))
    obs = jax.tree_util.tree_map(lambda x: x[0], s["obs"])
    memory = jax.nn.softmax(obs["prior"])
    f1 = task.fmp1(a)
    assert f1.init(jax.random.PRNGKey(0), obs) == {}
    q1, c1 = f1.apply({}, obs, memory, jnp.array(True), f1.init_carry())
    chex.assert_shape(q1, (a,))
    chex.assert_type(q1, jnp.float32)
    np.testing.assert_allclose(q1, obs["features"] * memory, rtol=1e-6)  # identity E_m and D
    assert c1 == ()
    f2 = task.fmp2(a)
    p2 = f2.init(jax.random.PRNGKey(0), obs)
    chex.assert_tree_all_finite(p2)
    apply2 = jax.jit(f2.apply)
    q2, c2 = apply2(p2, obs, memory, jnp.array(True), f2.init_carry())
    chex.assert_shape([q2, c2], (a,))
    chex.assert_type([q2, c2], jnp.float32)
    chex.assert_tree_all_finite((q2, c2))
    # FMP-2 reads E_o(o) at the first trial and m_t afterwards
    q_first, _ = apply2(p2, obs, jnp.zeros(a), jnp.array(True), f2.init_carry())
    q_later, _ = apply2(p2, obs, jnp.zeros(a), jnp.array(False), f2.init_carry())
    np.testing.assert_allclose(q_first, q2, rtol=1e-5)
    assert not np.allclose(q_first, q_later)


def test_pi0_trains_and_is_deterministic(splits):
    x, y = splits["pi0"][0][:128], splits["pi0"][1][:128]
    cfg = pi0.Pi0Config(epochs=3, batch_size=32, learning_rate=3e-3)
    params, losses = pi0.train_pi0(jax.random.PRNGKey(0), x, y, cfg)
    chex.assert_shape(losses, (3,))
    chex.assert_tree_all_finite((params, losses))
    assert losses[-1] < losses[0]
    logits = pi0.pi0_logits(params, splits["test"][0][:16])
    chex.assert_shape(logits, (16, 10))
    assert logits.dtype == np.float32
    params2, losses2 = pi0.train_pi0(jax.random.PRNGKey(0), x, y, cfg)
    chex.assert_trees_all_equal(params2, params)
    np.testing.assert_array_equal(losses2, losses)


def test_load_logits_file_with_no_samples_is_a_user_error(tmp_path):
    path = _write(tmp_path / "empty.npz", logits=np.zeros((0, 3), np.float32),
                  labels=np.zeros(0, np.int64))
    with pytest.raises(UserError) as exc:
        data.load_logits_file(path, "--train-logits")
    assert str(path) in str(exc.value)
