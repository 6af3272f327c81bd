"""tasks.speedups: the two-stage evaluation gives exactly the one-pass evaluation's arrays."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from fapl_jax import evaluation, policies
from fapl_jax.spec import EpisodeSpec
from tasks import speedups
from tasks.classification import task
from tests.conftest import table_samples


@pytest.mark.parametrize("num_passing", [2, 0])
def test_two_stage_evaluation_gives_the_one_pass_rollouts(num_passing):
    """Greedy heads (stateless; recurrent with per-seed params) run their first trials
    everywhere and whole episodes where those failed, beside open-loop and stochastic
    baselines in the same call: every array equals `evaluation.run_methods`'s. With no passing
    action every sample is redone (the one-pass fallback)."""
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
    two_stage = speedups.run_methods_two_stage(spec, methods, samples, key)
    assert list(two_stage) == list(one_pass)
    if num_passing:  # both stages ran: some episodes end early, some go past FIRST_TRIALS
        t = one_pass["FMP-2"]["trials"]
        assert 0.2 < (t <= speedups.FIRST_TRIALS).mean() < 0.9
    for name in methods:
        for field, v in one_pass[name].items():
            np.testing.assert_array_equal(two_stage[name][field], v, err_msg=f"{name} {field}")


def test_bucket_sizes_are_few_and_cover_n():
    assert [speedups._bucket(n) for n in (0, 8, 9, 13, 17, 25, 33, 49, 65, 97, 1500, 3000)] == \
        [8, 8, 12, 16, 24, 32, 48, 64, 96, 128, 1536, 3072]
