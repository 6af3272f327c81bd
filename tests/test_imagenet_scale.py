"""The 1000-class (ImageNet) setting on synthetic logits: SP = top-5, RE/LPRE analytic, batching."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from fapl_jax import evaluation, policies
from tasks.classification import cli, synthetic, task

C, N, EVAL_SEEDS = 1000, 2000, 5


@pytest.fixture(scope="module")
def file_2000():
    return synthetic.synthetic_logits(N, C, seed=1)


def test_synthetic_logits_are_deterministic_and_imagenet_like(file_2000):
    logits, labels = file_2000
    assert logits.shape == (N, C) and logits.dtype == np.float32 and labels.dtype == np.int32
    again, labels2 = synthetic.synthetic_logits(N, C, seed=1)
    np.testing.assert_array_equal(again, logits)
    np.testing.assert_array_equal(labels2, labels)
    assert abs(synthetic.topk_accuracy(logits, labels, 1) - 0.70) < 0.03
    assert abs(synthetic.topk_accuracy(logits, labels, 5) - 0.89) < 0.03


@pytest.fixture(scope="module")
def baseline_rollouts(file_2000):
    logits, labels = file_2000
    spec = task.episode_spec(C)
    methods = evaluation.baseline_methods(EVAL_SEEDS)
    return cli._rollouts_in_batches(spec, methods, logits, labels, jax.random.PRNGKey(0), 700)


def test_sp_tsr_is_the_files_top5_exactly(file_2000, baseline_rollouts):
    logits, labels = file_2000
    sp = baseline_rollouts["SP"]["passed"]
    assert sp.shape == (1, N)  # batches of 700 (last one padded) joined back to N
    top5 = np.argsort(-logits, axis=1)[:, :5]
    np.testing.assert_array_equal(sp[0], (top5 == labels[:, None]).any(1))
    assert sp.mean() == cli._pi0_topk(logits, labels, 5, 300)["top5"]


def test_re_and_lpre_match_their_analytic_pass_rates(file_2000, baseline_rollouts):
    logits, labels = file_2000
    top1 = synthetic.topk_accuracy(logits, labels, 1)
    want = {"RE": 5 / C, "LPRE": top1 + (1 - top1) * 4 / (C - 1)}
    for name, p in want.items():
        got = baseline_rollouts[name]["passed"].mean()
        # RE: binomial over N * seeds episodes; LPRE: only the 4 random trials after a miss vary
        se = np.sqrt(p * (1 - p) / (N * EVAL_SEEDS)) if name == "RE" else np.sqrt(
            (1 - top1) * (4 / (C - 1)) * (1 - 4 / (C - 1)) / (N * EVAL_SEEDS))
        assert abs(got - p) < 4 * se + 1e-12, (name, got, p, se)


def test_fmp2_starts_as_sp(file_2000):
    logits, labels = file_2000
    logits, labels = logits[:300], labels[:300]
    spec, qf = task.episode_spec(C), task.fmp2(C)
    samples = task.make_samples(logits, labels)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    params = jax.vmap(task.fmp2_init_near_sp(qf, obs0))(jax.random.split(jax.random.PRNGKey(0), 2))
    methods = {"SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
               "FMP-2": evaluation.Method(policies.greedy_policy(qf), params, True, 2)}
    r = evaluation.run_methods(spec, methods, samples, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(r["FMP-2"]["actions"], np.repeat(r["SP"]["actions"], 2, 0))
