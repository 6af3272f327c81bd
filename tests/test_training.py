"""The chunked driver: chunks == make_train, resume bit-identical, Ctrl-C, non-finite loss."""

from __future__ import annotations

import dataclasses
import os
import signal

import jax
import numpy as np
import pytest

from fapl_jax import curves, dqn, training
from fapl_jax.errors import UserError
from tasks.classification import task
from tests.conftest import table_samples

A = 8
CFG = dataclasses.replace(task.DEFAULT_DQN, num_updates=12, episodes_per_update=4,
                          batch_episodes=8, buffer_episodes=16, target_update_every=5)
DRIVER = training.DriverConfig(chunk_updates=4, checkpoint_every=1, validate_every=8)


@pytest.fixture(scope="module")
def setup():
    samples = table_samples(jax.random.PRNGKey(0), 24, A, 1, 2.0)
    val = table_samples(jax.random.PRNGKey(1), 10, A, 1, 2.0)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    return task.episode_spec(A), task.fmp2(A), samples, val, keys


def _run(setup, out, **kw):
    spec, qf, samples, val, keys = setup
    return training.train_chunked(spec, qf, kw.pop("cfg", CFG), keys, samples, out=out,
                                  name="fmp2", task="classification", validation=val,
                                  driver=DRIVER, **kw)


def _equal(a, b) -> bool:
    return jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda x, y: bool(np.array_equal(np.asarray(x), np.asarray(y))), a, b))


@pytest.fixture(scope="module")
def uninterrupted(setup, tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return out, *_run(setup, out)


def test_chunks_match_one_scan_and_write_curves(setup, uninterrupted):
    spec, qf, samples, _, keys = setup
    out, params, hist = uninterrupted
    ref_params, ref_hist = jax.jit(jax.vmap(dqn.make_train(spec, qf, CFG), in_axes=(0, None)))(
        keys, samples)
    np.testing.assert_allclose(hist["loss"], np.asarray(ref_hist["loss"]), rtol=1e-5, atol=1e-6)
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda x, y: np.allclose(x, y, rtol=1e-4, atol=1e-6), params, ref_params))
    rows = curves.read_curves(out / "curves.csv")
    assert [r["update"] for r in rows if r["seed"] == 0] == [4, 8, 12]
    assert [r["val_tsr"] is not None for r in rows if r["seed"] == 1] == [False, True, True]
    assert all(0.0 <= r["val_tsr"] <= 1.0 for r in rows if r["val_tsr"] is not None)
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert not (out / "resume" / "fmp2.msgpack").exists()  # deleted when the head finished


def test_ctrl_c_then_resume_is_bit_identical(setup, uninterrupted, tmp_path):
    _, params, hist = uninterrupted

    def press_ctrl_c(done):
        if done == 4:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(training.TrainingStopped, match="update 4/12"):
        _run(setup, tmp_path, on_chunk=press_ctrl_c)
    assert (tmp_path / "resume" / "fmp2.msgpack").is_file()
    assert [r["update"] for r in curves.read_curves(tmp_path / "curves.csv")] == [4, 4]
    assert not [p for p in tmp_path.rglob("*.tmp")]
    resumed, hist2 = _run(setup, tmp_path, resume=True)
    assert _equal(resumed, params)
    np.testing.assert_array_equal(hist2["loss"], hist["loss"])
    rows = curves.read_curves(tmp_path / "curves.csv")
    assert [r["update"] for r in rows if r["seed"] == 0] == [4, 8, 12]


def test_resume_refuses_other_settings(setup, tmp_path):
    def press_ctrl_c(done):
        os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(training.TrainingStopped):
        _run(setup, tmp_path, on_chunk=press_ctrl_c)
    with pytest.raises(UserError, match="other settings.*config"):
        _run(setup, tmp_path, resume=True, cfg=dataclasses.replace(CFG, learning_rate=0.5))
    with pytest.raises(UserError, match="other settings.*variant"):
        _run(setup, tmp_path, resume=True, variant={"reward": "binary"})


def test_non_finite_loss_is_a_one_line_error(setup, tmp_path):
    spec, qf, samples, val, keys = setup
    bad = jax.tree_util.tree_map(lambda x: x, samples)
    bad["obs"]["features"] = bad["obs"]["features"].at[:, 0].set(np.nan)
    with pytest.raises(UserError, match=r"non-finite at update \d+ \(seed 0\); lower") as exc:
        training.train_chunked(spec, qf, CFG, keys, bad, out=tmp_path, name="fmp2",
                               task="classification", driver=DRIVER)
    assert "\n" not in str(exc.value)


def test_curves_png_has_a_validation_column_only_where_measured():
    """3 panels per head with a validation tsr, 2 without (no empty validation axes)."""
    import struct

    def width(rows):
        png = curves.plot_png({"fmp1": rows})
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        return struct.unpack(">I", png[16:20])[0]          # IHDR width in pixels

    row = {"head": "fmp1", "seed": 0, "loss": 0.1, "collect_success": 0.5, "epsilon": 0.9, "wall_s": 1.0}
    without = [dict(row, update=u, val_tsr=None) for u in (10, 20)]
    with_val = [dict(r, val_tsr=0.7) for r in without]
    assert width(with_val) == 3 * width(without) // 2
