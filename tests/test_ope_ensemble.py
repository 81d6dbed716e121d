"""The FQE ensemble on the linear-quadratic task: its spread is the estimate's uncertainty (it shrinks with more
data), and its lower bound ranks a policy that leaves the data's support below one of equal value that stays in
it."""

from __future__ import annotations

import linear_quadratic as lq
import numpy as np
import pytest
from test_ope import GAMMA, linear_policy

from sb3_bcql.datasets import build_datasets, record_dataset
from sb3_bcql.evaluation.ope import FQE, FQEEnsemble, select_policy

#: small networks and batches (a member fits 3000 steps in about 4 s); at lr 1e-3 a member's fit has converged,
#: at 3e-4 the seeds alone spread the values more than the data does
ENSEMBLE_SETTINGS = {"learning_rate": 1e-3, "gamma": GAMMA, "batch_size": 64, "policy_kwargs": {"net_arch": [32, 32]}}
#: two gains of equal value on this task with the actions clipped to [-1, 1] (-0.5114 and -0.5115, computed by
#: rolling out 2001 start states for 200 steps): -0.6 stays near the data below, -3.22 saturates where it does not
IN_SUPPORT, OFF_SUPPORT = -0.6, -3.22
#: the members' prior scale on the narrow data: about the width of its value range (11), 20 times the values
PRIOR_SCALE = 10.0


@pytest.fixture(scope="module")
def lq_random_small(minari_root):
    """1000 uniform-random steps of the linear-quadratic task (20 episodes): a tenth of ``lq_random``."""
    lq.register()
    return build_datasets(
        lq.ENV_ID, ["random"], n_steps=1000, ref_scores=(-100.0, 0.0), namespace="small", progress=False
    )["random"]


@pytest.fixture(scope="module")
def lq_narrow(minari_root):
    """5000 steps of a behaviour policy ``a = -0.6 s + N(0, 0.05^2)``: the data covers actions near that line
    only."""
    lq.register()
    rng = np.random.default_rng(0)

    def behaviour(observations):
        return np.clip(IN_SUPPORT * observations + rng.normal(0.0, 0.05, observations.shape), -1, 1).astype(np.float32)

    return record_dataset(behaviour, lq.ENV_ID, 5000, "test/lq/narrow-v0", seed=0, progress=False)


def test_the_ensemble_spread_shrinks_with_more_data(lq_random, lq_random_small):
    spreads = {}
    for name, dataset in (("small", lq_random_small), ("large", lq_random)):
        ensemble = FQEEnsemble(linear_policy(IN_SUPPORT), dataset, n_members=4, **ENSEMBLE_SETTINGS)
        estimate = ensemble.learn(3000).estimate()
        assert len(estimate.members) == 4 and estimate.lower_bound < estimate.initial_value
        spreads[name] = estimate.spread
    assert spreads["large"] < 0.5 * spreads["small"], spreads


def test_members_fit_on_different_resamples_of_the_episodes(lq_random_small):
    members = FQEEnsemble(linear_policy(IN_SUPPORT), lq_random_small, n_members=2, **ENSEMBLE_SETTINGS).members
    episodes = [int(member.replay_buffer.truncations.sum()) for member in members]  # every episode ends truncated
    observations = [member.replay_buffer.observations[:, 0].sum().item() for member in members]
    assert episodes == [18, 18]  # 20 less the 2 held out, drawn with replacement
    assert observations[0] != observations[1]
    plain = FQE(linear_policy(IN_SUPPORT), lq_random_small, seed=0, **ENSEMBLE_SETTINGS)
    assert plain.replay_buffer.observations[:, 0].sum().item() != observations[0]  # bootstrap=False: each once


def test_the_lower_bound_ranks_a_policy_off_the_data_below_one_of_equal_value(lq_narrow):
    candidates = {"in support": linear_policy(IN_SUPPORT), "off support": linear_policy(OFF_SUPPORT)}
    ranked = select_policy(
        candidates, lq_narrow, 3000, ensemble_size=4, objective="lower_bound", max_bellman_ratio=None,
        prior_scale=PRIOR_SCALE, **ENSEMBLE_SETTINGS,
    )  # fmt: skip
    by_name = {entry.name: entry for entry in ranked}
    table = ranked.to_markdown()
    # FQE over-values the policy off the data (-0.499 against -0.594 here): by value it would be chosen ...
    assert by_name["off support"].estimate.initial_value > by_name["in support"].estimate.initial_value, table
    # ... but its members disagree (the priors' doing: without them the spreads are about equal), and
    # its lower bound ranks it last. Measured at ensemble seeds 0, 10, 20 with 8 members: spread ratios 8.0, 1.7
    # and 4.5, the in-support policy first at 0 and 20, not at 10 (benchmarks/results/ope_ensemble.md)
    assert by_name["off support"].ensemble.spread > 3 * by_name["in support"].ensemble.spread, table
    assert ranked.best == "in support", table
    assert "lower bound" in ranked.to_markdown()


def test_the_ensemble_and_the_lower_bound_refuse_bad_settings_before_any_fit(lq_random_small):
    policy = linear_policy(IN_SUPPORT)
    with pytest.raises(ValueError, match="`n_members` must be an integer >= 2"):
        FQEEnsemble(policy, lq_random_small, n_members=1)
    with pytest.raises(TypeError, match="`bootstrap` is set by FQEEnsemble"):
        FQEEnsemble(policy, lq_random_small, bootstrap=False)
    with pytest.raises(ValueError, match="give `ensemble_size` >= 2"):
        select_policy([policy], lq_random_small, 10, objective="lower_bound")
    with pytest.raises(ValueError, match="`objective` must be one of 'value', 'lower_bound'"):
        select_policy([policy], lq_random_small, 10, objective="median")
    with pytest.raises(ValueError, match="`confidence` must be"):
        FQEEnsemble(policy, lq_random_small, n_members=2).estimate(confidence=1.0)
