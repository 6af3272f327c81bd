"""Reorientation learning: clouds, networks, BC, a known re-choice for DQN, RE's identity, CLI."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import synthetic_tables  # noqa: E402

from fapl_jax import dqn, evaluation, metrics, policies  # noqa: E402
from tasks.reorientation import bc, learning, networks, sp_sim, task  # noqa: E402
from tasks.reorientation.pointclouds import build_clouds, object_points, sample_poses  # noqa: E402


@pytest.fixture(scope="module")
def tables_dir(tmp_path_factory):
    return synthetic_tables.write_folder(str(tmp_path_factory.mktemp("tables")), 64, 24)


@pytest.fixture(scope="module")
def geometry(tables_dir):
    _, manifest = learning.load_tables(tables_dir, "train")
    return learning.load_geometry(manifest)


def test_clouds_match_numpy(geometry, tables_dir):
    table, _ = learning.load_tables(tables_dir, "test")
    poses = sample_poses(table)
    clouds = np.asarray(build_clouds(jnp.asarray(geometry.points),
                                     jnp.asarray(table["object_id"], jnp.int32),
                                     jnp.asarray(poses)))
    chex.assert_shape(clouds, (24, 27, networks_points(geometry), 3))
    i, k = 5, 13
    pts = geometry.points[table["object_id"][i]].astype(np.float64)
    want = pts @ poses[i, k, :3, :3].T.astype(np.float64) + poses[i, k, :3, 3]
    np.testing.assert_allclose(clouds[i, k], want, atol=1e-5)


def networks_points(geometry):
    return geometry.points.shape[1]


def test_object_points_deterministic(geometry):
    from tasks.reorientation.selfassess.objects import get_objects

    again = object_points([o.mesh for o in get_objects()])
    np.testing.assert_array_equal(again, geometry.points)


def test_grouping_indices_are_rigid_invariant(geometry):
    rot = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    moved = geometry.points @ rot.T + np.array([0.3, -0.2, 0.1])
    g = networks.grouping_indices(moved[:3])
    for key in ("c1", "c2"):
        np.testing.assert_array_equal(g[key], geometry.groups[key][:3])


def test_network_shapes_and_finiteness(geometry, tables_dir):
    table, _ = learning.load_tables(tables_dir, "test")
    params = learning.pi0_template(geometry)
    samples = learning.engine_samples(params, geometry, table)
    chex.assert_shape(samples["obs"]["prior"], (24, 25))
    chex.assert_shape(samples["obs"]["features"], (24, 25, networks.EMBED))
    chex.assert_tree_all_finite(samples["obs"])
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    for qf, carry_shape in ((task.fmp1(), None), (task.fmp2(), (25,))):
        p = qf.init(jax.random.PRNGKey(1), obs0)
        q, carry = qf.apply(p, obs0, jnp.ones(25), jnp.array(True), qf.init_carry())
        chex.assert_shape(q, (25,))
        chex.assert_type(q, jnp.float32)
        chex.assert_tree_all_finite(q)
        if carry_shape:
            chex.assert_shape(carry, carry_shape)


@pytest.mark.parametrize("freeze", task.FREEZE)
def test_fmp1_decoder_starts_as_pi0_head(geometry, tables_dir, freeze):
    """With m = 1 everywhere, FMP-1 initialised from pi0 scores exactly like pi0, whether it
    reads the cached E_o(o) or NE's features through its own copy of the rest of E_o."""
    table, _ = learning.load_tables(tables_dir, "test")
    params0 = learning.pi0_template(geometry)
    samples = learning.engine_samples(params0, geometry, table, freeze)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    qf = task.fmp1(freeze)
    p = task.init_from_pi0("fmp1", freeze, qf, params0, obs0)(jax.random.PRNGKey(0))
    q, _ = qf.apply(p, obs0, jnp.ones(25), jnp.array(True), ())
    np.testing.assert_allclose(q, obs0["prior"], rtol=1e-5, atol=1e-5)


def test_ne_features_and_the_rest_of_e_o_make_e_o(geometry, tables_dir):
    """freeze "ne": obs["ne_features"] [N, 27, F]; CandidateEncoder with pi0's weights on them
    gives the cached E_o(o) [N, 25, D]; FMP-2's trained E_o starts as pi0's."""
    table, _ = learning.load_tables(tables_dir, "test")
    params0 = learning.pi0_template(geometry)
    samples = learning.engine_samples(params0, geometry, table, "ne")
    ne, feats = samples["obs"]["ne_features"], samples["obs"]["features"]
    chex.assert_shape(ne, (len(table["index"]), 27, 128))
    upper = {k: v for k, v in params0["encoder"].items() if k != "PointEncoder_0"}
    e = jax.vmap(lambda f: networks.CandidateEncoder().apply({"params": upper}, f))(ne)
    np.testing.assert_allclose(e, feats, rtol=1e-5, atol=1e-5)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    qf = task.fmp2("ne")
    p = task.init_from_pi0("fmp2", "ne", qf, params0, obs0)(jax.random.PRNGKey(0))
    chex.assert_trees_all_equal(p["obs_encoder"]["layers_0"], upper)
    assert task.init_from_pi0("fmp2", "encoder", task.fmp2(), params0, obs0) is None


def test_bc_loss_decreases(geometry, tables_dir):
    table, _ = learning.load_tables(tables_dir, "train")
    c_ref = task.reference_cost(table["passed"], table["cost"])
    _, losses = learning.train_pi0(jax.random.PRNGKey(0), geometry, table, c_ref,
                                   task.Pi0Config(epochs=4, batch_size=16, learning_rate=3e-3))
    assert np.isfinite(losses).all()
    assert losses[-1] < losses[0]


def test_reward_formula():
    passed = np.array([True, True, False])
    cost = np.array([5.0, 20.0, np.inf], np.float32)
    np.testing.assert_allclose(task.trial_reward(passed, cost, 10.0), [1.0, 0.5, 0.0])
    cost_r = task.episode_spec(10.0).reward(jnp.asarray(passed), jnp.asarray(cost))
    binary = task.episode_spec(10.0, "binary").reward(jnp.asarray(passed), jnp.asarray(cost))
    chex.assert_type(binary, jnp.float32)
    np.testing.assert_allclose(cost_r, [1.0, 0.5, 0.0])
    np.testing.assert_array_equal(binary, [1.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="reward='shaped'"):
        task.episode_spec(10.0, "shaped")


def _known_rechoice_samples(n=32):
    """Identical observations; 3/4 of the samples pass at candidate 0 (and at 1, at twice the
    cost), the rest only at 2. Optimal: try 0 (Q = 0.75 + 0.25 * 0.2 = 0.8), and after its
    failure re-choose 2 (Q = 1) rather than 1 (Q = 0.2, it fails whenever 0 does). SP, following
    pi0's ranking 0 > 1 > 2, wastes a trial on 1."""
    prior = np.zeros((n, 25), np.float32)
    prior[:, :3] = [0.9, 0.8, 0.7]
    features = np.ones((n, 25, networks.EMBED), np.float32)
    passed = np.zeros((n, 25), bool)
    a = np.arange(n) < 3 * n // 4
    passed[a, 0] = passed[a, 1] = True
    passed[~a, 2] = True
    cost = np.where(passed, 1.0, np.inf).astype(np.float32)
    cost[a, 1] = 2.0
    return task.make_samples(prior, features, passed, cost), ~a


def test_dqn_learns_known_rechoice():
    samples, b = _known_rechoice_samples()
    spec = task.episode_spec(1.0)
    qf = task.fmp2()
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=500, learning_rate=3e-3,
                              episodes_per_update=32, batch_episodes=64, buffer_episodes=4096,
                              target_update_every=50)
    params, hist = jax.jit(dqn.make_train(spec, qf, cfg))(jax.random.PRNGKey(0), samples)
    chex.assert_tree_all_finite(hist["loss"])
    methods = {"SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
               "FMP-2": evaluation.Method(policies.greedy_policy(qf), params, False, 1)}
    r = evaluation.run_methods(spec, methods, samples, jax.random.PRNGKey(1))
    nb = int(b.sum())
    np.testing.assert_array_equal(r["SP"]["actions"][0, b, :3], np.tile([0, 1, 2], (nb, 1)))
    np.testing.assert_array_equal(r["FMP-2"]["actions"][0, b, :2], np.tile([0, 2], (nb, 1)))
    np.testing.assert_array_equal(r["FMP-2"]["actions"][0, ~b, 0], 0)
    assert r["FMP-2"]["passed"].all()
    assert r["FMP-2"]["trials"].mean() < r["SP"]["trials"].mean()
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    q0, carry = qf.apply(params, obs0, jnp.ones(25), jnp.array(True), qf.init_carry())
    q1, _ = qf.apply(params, obs0, jnp.ones(25).at[0].set(0.0), jnp.array(False), carry)
    # the greedy path's values (off-path ones, e.g. Q(s0, 2), are rarely explored)
    np.testing.assert_allclose(q0[0], 0.8, atol=0.08)
    # FMP-2's Q is a tanh GRU state (identity D): values near 1 need saturation, hence 0.12
    np.testing.assert_allclose(q1[jnp.array([1, 2])], [0.2, 1.0], atol=0.12)


def test_re_matches_analytic_on_table(geometry, tables_dir):
    table, _ = learning.load_tables(tables_dir, "test")
    samples = task.make_samples(np.zeros((24, 25)), np.zeros((24, 25, 2)), table["passed"],
                                table["cost"])
    spec = task.episode_spec(5.0)
    methods = {"RE": evaluation.Method(policies.random_exploration(), None, False, 800)}
    r = evaluation.run_methods(spec, methods, samples, jax.random.PRNGKey(3))
    got = r["RE"]["passed"].mean()
    want = metrics.re_pass_probability(table["passed"].sum(1), 25, 5).mean()
    se = np.sqrt(want * (1 - want) / r["RE"]["passed"].size)
    assert abs(got - want) < 4 * se + 1e-9


def test_train_and_evaluate_cli(tables_dir, tmp_path, capsys):
    import evaluate
    import train

    out = tmp_path / "ckpt"
    # without a dqn split, --fa-split dqn (the default) is refused before any work
    assert train.main(["--task", "reorientation", "--tables", tables_dir, "--out", str(out)]) == 2
    assert "no dqn.npz" in capsys.readouterr().err
    assert not (out / "pi0.msgpack").exists()
    with_dqn = synthetic_tables.write_folder(str(tmp_path / "tables_dqn"), n_dqn=24, n_test2=12)
    assert train.main(["--task", "reorientation", "--tables", with_dqn, "--out", str(out), "--fa-split", "dqn",
                       "--pi0-epochs", "1", "--num-updates", "4", "--seeds", "2"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["task"] == "reorientation" and manifest["num_seeds"] == 2
    assert manifest["fa_split"] == "dqn" and manifest["num_fa_tasks"] == 24 and manifest["num_train"] == 48
    assert manifest["tables"] == with_dqn            # outside the checkout: as given
    assert manifest["sp_sim"]["bandwidth"] in [float(b) for b in sp_sim.BANDWIDTHS]
    ev = tmp_path / "ev"
    assert evaluate.main(["--task", "reorientation", "--tables", with_dqn, "--checkpoints",
                          str(out), "--out", str(ev), "--case", "2", "--plot", str(ev)]) == 0
    res = json.loads((ev / "results.json").read_text())
    assert set(res["methods"]) == {"RE", "LPRE", "SP", "SP-sim", "FMP-1", "FMP-2", "Oracle"}
    for m in res["methods"].values():
        assert 0.0 <= m["tsr"] <= 1.0 and len(m["tsr_ci"]) == 2 and "pc_inv" in m
    assert res["methods"]["Oracle"]["tsr"] == pytest.approx(
        float(np.mean(learning.load_tables(with_dqn, "test")[0]["passed"].any(1))))
    assert (ev / "reorientation_case_2.png").stat().st_size > 0
    # the second test split: the same heads on other samples
    assert evaluate.main(["--task", "reorientation", "--tables", with_dqn, "--checkpoints", str(out),
                          "--out", str(ev / "t2"), "--split", "test2"]) == 0
    res2 = json.loads((ev / "t2" / "results.json").read_text())
    assert res2["split"] == "test2" and res2["num_samples"] == 12
    assert res2["methods"]["Oracle"]["tsr"] == pytest.approx(
        float(np.mean(learning.load_tables(with_dqn, "test2")[0]["passed"].any(1))))
    # a classification checkpoint folder is refused with a one-line error
    assert evaluate.main(["--task", "reorientation", "--tables", tables_dir,
                          "--checkpoints", "data/classification", "--out", str(ev)]) == 2


def test_paper_freeze_set_and_a0_from_pi0_train_and_evaluate(tmp_path):
    """--freeze ne --first-action pi0: the manifest says so, evaluation rebuilds the same heads
    from it, and both heads open every test episode with pi0's pick."""
    import train

    from tasks.reorientation import cli

    tables = synthetic_tables.write_folder(str(tmp_path / "tables"), n_dqn=24, n_test2=12)
    out = tmp_path / "ckpt"
    assert train.main(["--task", "reorientation", "--tables", tables, "--out", str(out),
                       "--pi0-epochs", "1", "--num-updates", "4", "--seeds", "2",
                       "--freeze", "ne", "--first-action", "pi0"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["arch"] == {"freeze": "ne", "first_action": "pi0"}
    _, samples, fa, man, c_ref = cli._load_run(out, tables)
    chex.assert_rank(samples["obs"]["ne_features"], 3)
    methods = {f"FMP-{i}": evaluation.head_method(cli.head_qf(f"fmp{i}", man["arch"]), fa[f"fmp{i}"])
               for i in (1, 2)}
    r = evaluation.run_methods(task.episode_spec(c_ref), methods, samples, jax.random.PRNGKey(0))
    first = np.asarray(samples["obs"]["prior"]).argmax(1)
    for name in methods:
        np.testing.assert_array_equal(r[name]["actions"][:, :, 0], np.broadcast_to(first, (2, len(first))))
    from fapl_jax.errors import UserError
    with pytest.raises(UserError, match="arch .* is not one this code reads"):
        cli.run_arch({"arch": {"freeze": "everything"}})


def test_pi0_is_reused_only_for_the_same_train_table(geometry, tables_dir, tmp_path, monkeypatch, capsys):
    """OUT/pi0.msgpack is reused when seed, config, size, c_ref and the train table's sha256
    match, and retrained when only the table's bytes differ (same size, another draw)."""
    import argparse

    from tasks.reorientation import cli

    calls = []

    def fake_bc(key, geo, table, c_ref, cfg, progress=None):   # BC itself is tested above
        calls.append(1)
        return learning.pi0_template(geo), np.array([0.5])

    monkeypatch.setattr(learning, "train_pi0", fake_bc)
    monkeypatch.setattr(learning, "pi0_top1_pass", lambda samples: 0.5)
    args = argparse.Namespace(pi0_epochs=1, seed=0, labels="kinematic", retrain_pi0=False, physics=None)
    table, _ = learning.load_tables(tables_dir, "train")
    fit = lambda sha: cli._pi0(tmp_path, args, geometry, table, 10.0, lambda p: None, sha)  # noqa: E731
    fit("a" * 64)
    fit("a" * 64)
    assert len(calls) == 1 and "reusing" in capsys.readouterr().out
    _, man = fit("b" * 64)
    assert len(calls) == 2 and man["train_sha256"] == "b" * 64
