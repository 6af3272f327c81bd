"""fapl_jax.evaluation's strategies: two-stage and compacted give exactly the one-pass
rollout's arrays (the reference)."""

from __future__ import annotations

import logging

import jax
import numpy as np
import pytest

from fapl_jax import compaction, evaluation, policies
from fapl_jax.spec import EpisodeSpec
from tasks.classification import task
from tests.conftest import table_samples


@pytest.mark.parametrize("num_passing, staged", [(7, True), (0, False)])
def test_two_stage_evaluation_gives_the_one_pass_rollouts(monkeypatch, num_passing, staged):
    """Greedy heads (stateless; recurrent with per-seed params) run their first trials
    everywhere and whole episodes where those failed, beside open-loop and stochastic
    baselines in the same call: every array equals `evaluation.run_methods`'s. With no passing
    action every sample would be redone, so it falls back to one pass."""
    calls = []
    run = evaluation.run_with_keys

    def spy(spec, methods, samples, keys, size=None):
        calls.append((spec.max_trials, sorted(methods), size))
        return run(spec, methods, samples, keys, size)

    a, n = 8, 3000
    spec = EpisodeSpec(num_actions=a, memory="normalized")
    samples = table_samples(jax.random.PRNGKey(7), n, a, num_passing, 1.0)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    fmp2 = task.fmp2(a)
    params = jax.vmap(lambda k: fmp2.init(k, obs0))(jax.random.split(jax.random.PRNGKey(2), 2))
    methods = {"FMP-1": evaluation.Method(policies.greedy_policy(task.fmp1(a)), {}, False, 1),
               "FMP-2": evaluation.head_method(fmp2, params),
               "SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
               "LPRE": evaluation.Method(policies.learned_then_random(), None, False, 2)}
    key = jax.random.PRNGKey(3)
    one_pass = evaluation.run_methods(spec, methods, samples, key)
    monkeypatch.setattr(evaluation, "run_with_keys", spy)
    two_stage = evaluation.run_methods(spec, methods, samples, key, strategy="two_stage")
    assert list(two_stage) == list(one_pass)
    heads = ["FMP-1", "FMP-2"]
    assert calls[0] == (5, ["LPRE", "SP"], None)  # the baselines in their own single pass
    calls.pop(0)
    assert calls[0] == (1, heads, 3072)  # stage 1: every sample (padded), the heads only
    if staged:  # stage 2: whole episodes on the samples some head failed first, far fewer
        assert calls[1][:2] == (5, heads) and calls[1][2] <= 1536
        assert (one_pass["FMP-1"]["trials"] > 1).any()
    else:
        assert calls[1] == (5, heads, 3072)
    for name in methods:
        for field, v in one_pass[name].items():
            np.testing.assert_array_equal(two_stage[name][field], v, err_msg=f"{name} {field}")


def test_bucket_sizes_are_few_and_cover_n():
    assert [evaluation._bucket(n) for n in (0, 8, 9, 13, 17, 25, 33, 49, 65, 97, 1500, 3000)] == \
        [8, 8, 12, 16, 24, 32, 48, 64, 96, 128, 1536, 3072]


def _localization_methods(size: int, channels: int, obs0: dict) -> dict:
    """Every localization head (random params, 2 seeds) and the baselines, SP-k included."""
    from tasks.localization import task as loc

    methods = {"LPRE": evaluation.Method(policies.learned_then_random(), None, False, 2),
               "SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
               "SP-k": evaluation.Method(policies.eliminating_policy(), None, False, 1)}
    rng = np.random.default_rng(10)
    for name in loc.FA_METHODS:
        qf = loc.fa_qfunction(name, size, channels)
        shapes = jax.eval_shape(lambda k, qf=qf: qf.init(k, obs0), jax.random.PRNGKey(0))
        params = jax.tree_util.tree_map(  # every weight non-zero (gates too): memory matters
            lambda s: rng.normal(scale=0.3, size=(2, *s.shape)).astype(s.dtype), shapes)
        methods[name] = evaluation.Method(loc.fa_greedy(name, size, channels), params, True, 2)
    return methods


def test_compacted_evaluation_gives_the_one_pass_rollouts(monkeypatch, caplog):
    """Localization's heads (FMP-1, FMP-1.5, recurrent FMP-2) trial by trial on the episodes
    still going, beside LPRE, SP and SP-k in one pass: every array equals
    `evaluation.run_methods`'s (k = 3). Shrinking batches, padding (n = 37) and heads that
    fail every trial on some samples are all in it; k = 5 then compiles no new selection."""
    from tasks.localization import task as loc

    size, channels, n = 16, 4, 37
    rng = np.random.default_rng(0)
    samples = loc.make_samples(rng.normal(size=(n, size, size, channels)).astype(np.float16),
                               rng.normal(size=(n, size * size)).astype(np.float32),
                               rng.integers(0, size, (n, 2)))
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    widths, select = [], compaction._select
    jax.clear_caches()  # another test in this worker may have compiled _select
    monkeypatch.setattr(compaction, "_select",
                        lambda *a: widths.append((a[0], a[4].shape, a[-1])) or select(*a))
    methods = _localization_methods(size, channels, obs0)
    for k in (3, 5):
        spec, key = loc.episode_spec(k, size), jax.random.PRNGKey(k)
        with jax.log_compiles(), caplog.at_level(logging.WARNING):
            compacted = evaluation.run_methods(spec, methods, samples, key, strategy="compacted")
        if k == 5:
            break
        one_pass = evaluation.run_methods(spec, methods, samples, key)
        assert list(compacted) == list(one_pass)
        for name in methods:
            for field, v in one_pass[name].items():
                np.testing.assert_array_equal(compacted[name][field], v,
                                              err_msg=f"k={k} {name} {field}")
        trials = one_pass["FMP-1"]["trials"]
        assert (trials == 1).any() and (trials == loc.MAX_TRIALS).any()
    assert {shape for _, shape, _ in widths} == {(2, 48)}  # 37 samples: 3 chunks of 16
    assert widths[0][2] == 3 and min(c for *_, c in widths) < 3  # then only the going
    # one compile per head for both ks and every trial: its policy is one object
    compiles = [r for r in caplog.messages if "compilation of jit(_select)" in r]
    assert len({id(p) for p, *_ in widths}) == len(loc.FA_METHODS) == len(compiles)


def test_compacted_evaluation_leaves_several_devices_to_the_sharded_pass(monkeypatch):
    """With more than one device the compacted strategy is the one pass, which shards the
    samples (the compacted loop runs on one device)."""
    calls = []
    monkeypatch.setattr(evaluation.jax, "devices", lambda: ["cpu:0", "cpu:1"])
    monkeypatch.setattr(evaluation, "run_with_keys", lambda *a: calls.append(a) or "one pass")
    spec = EpisodeSpec(num_actions=4)
    samples = table_samples(jax.random.PRNGKey(0), 5, 4, 1, 1.0)
    qf = task.fmp1(4)
    methods = {"FMP-1": evaluation.Method(policies.greedy_policy(qf), {}, False, 1)}
    assert evaluation.run_methods(spec, methods, samples, jax.random.PRNGKey(1),
                                  strategy="compacted") == "one pass"
    assert len(calls) == 1 and list(calls[0][1]) == ["FMP-1"]


def test_an_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="strategy 'fast': use one of one_pass, two_stage"):
        evaluation.run_methods(EpisodeSpec(num_actions=4), {}, {}, jax.random.PRNGKey(0), "fast")


def test_method_keys_do_not_depend_on_the_subset_evaluated():
    """Over a task's full method list (key_names) a method draws the same keys whichever
    subset is evaluated; with all of them given they are the keys of the default split, so
    full evaluations are unchanged; a random policy then rolls out the same episodes."""
    re = evaluation.Method(policies.random_exploration(), None, False, 3)
    sp = evaluation.Method(policies.sorting_policy(), None, False, 1)
    full = {"LPRE": evaluation.Method(policies.learned_then_random(), None, False, 2),
            "RE": re, "SP": sp, "FMP-1": sp}
    key, names = jax.random.PRNGKey(5), ["RE", "LPRE", "SP", "FMP-1"]
    want = evaluation.method_keys(full, key, 10)
    np.testing.assert_array_equal(evaluation.method_keys(full, key, 10, names)["RE"], want["RE"])
    subset = evaluation.method_keys({"RE": re, "SP": sp}, key, 10, names)
    assert set(subset) == {"RE", "SP"}
    np.testing.assert_array_equal(subset["RE"], want["RE"])
    assert not np.array_equal(evaluation.method_keys({"RE": re, "SP": sp}, key, 10)["RE"], want["RE"])
    spec = EpisodeSpec(num_actions=6, memory="normalized")
    samples = table_samples(jax.random.PRNGKey(1), 10, 6, 1, 1.0)
    a = evaluation.run_methods(spec, full, samples, key, key_names=names)["RE"]["actions"]
    b = evaluation.run_methods(spec, {"RE": re}, samples, key, key_names=names)["RE"]["actions"]
    np.testing.assert_array_equal(a, b)
