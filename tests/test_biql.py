"""BIQL: the boundary term of BCQL on IQL's Gaussian actor (sb3_bcql.bcql.boundary on IQL)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_bcql import BIQL, CQL, IQL
from sb3_bcql.bcql.generators import BoundaryStateGenerator, gaussian_entropy

#: small networks, a BC reference and a short generator fit
SMALL = dict(
    policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, seed=0, reference_policy="bc", reference_steps=20,
    generator_steps=10, generator_batch_size=8,
)  # fmt: skip


def flat(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()])


def test_lambda_zero_is_iql_with_the_same_seed(pendulum_random):
    """The reference and the generator run on their own RNG streams: without the term, BIQL trains IQL's weights."""
    biql = BIQL("MlpPolicy", None, pendulum_random, boundary_weight=0.0, **SMALL).learn(30)
    settings = {k: v for k, v in SMALL.items() if not k.startswith(("reference", "generator"))}
    settings["policy_kwargs"] = dict(net_arch=[16, 16], state_dependent_std=True)  # BIQL's policy
    iql = IQL("MlpPolicy", None, pendulum_random, **settings).learn(30)
    assert th.equal(flat(biql.policy), flat(iql.policy))


def test_the_term_raises_the_policys_entropy_at_boundary_states(pendulum_random):
    terms = {}
    for weight in (0.0, 5.0):
        model = BIQL(
            "MlpPolicy", None, pendulum_random, boundary_weight=weight, boundary_entropy_estimator="sampled", **SMALL
        ).learn(200)
        terms[weight] = model.boundary_diagnostics(256)["policy_entropy_generated"]
    assert terms[5.0] > terms[0.0] + 0.5, terms  # the literal term widens the policy where G puts its states


def test_matched_hinge_is_zero_above_the_reference_and_moves_the_spread_below(pendulum_random):
    model = BIQL("MlpPolicy", None, pendulum_random, boundary_entropy_estimator="matched", **SMALL)
    model.learn(1)  # the reference and the generator
    batch = model.replay_buffer.sample(32)
    states = model.generator.sample(batch.observations)
    with th.no_grad():
        reference = gaussian_entropy(model._reference_distribution(states)[1])
    for shift, expect_zero in ((+2.0, True), (-2.0, False)):
        log_std = model._reference_distribution(states)[1] + shift  # the policy above / below the reference
        log_std = log_std.clone().requires_grad_(True)
        mean = th.zeros_like(log_std, requires_grad=True)
        entropy = model._entropy(mean, log_std)
        gap = th.relu(reference - entropy).mean()
        gap.backward()
        assert (float(gap) == 0.0) == expect_zero
        assert (float(log_std.grad.abs().sum()) == 0.0) == expect_zero
        assert mean.grad is None or float(mean.grad.abs().sum()) == 0.0  # a Gaussian's entropy ignores its mean
    # the term BIQL adds is that hinge, weighted by lambda, on its own actor at the generated states
    th.manual_seed(0)
    term, logged = model._actor_regularizer(batch)
    assert term is not None and term.requires_grad
    assert float(term) == pytest.approx(model.boundary_weight * float(logged["train/boundary_entropy_gap"]))


def test_gaussian_entropy_is_the_closed_form():
    log_std = th.tensor([[0.0, -1.0], [0.5, 0.5]])
    expected = th.distributions.Normal(th.zeros(2, 2), log_std.exp()).entropy().sum(-1)
    th.testing.assert_close(gaussian_entropy(log_std), expected)


def test_the_generator_climbs_a_gaussian_references_spread():
    """With BIQL's default estimator the generator's gradient follows the reference's log std (its mean says
    nothing here): a reference whose spread grows with the state draws the boundary states up, one whose spread
    shrinks draws them down (measured: +0.059 and -0.036 at beta_G 1, 300 steps)."""
    data = th.randn(512, 1, generator=th.Generator().manual_seed(0)) * 0.1
    moved = []
    for sign in (1.0, -1.0):
        generator = BoundaryStateGenerator(1, entropy_estimator="gaussian", seed=0)
        generator.fit(data, lambda s, sign=sign: (th.zeros_like(s), sign * s), n_steps=300, batch_size=64)
        moved.append(float((generator.sample(data) - data).mean()))
    assert moved[0] > 0.02 and moved[1] < -0.02, moved


def test_bc_reference_fits_the_data_actions(pendulum_random):
    model = BIQL("MlpPolicy", None, pendulum_random, **{**SMALL, "reference_steps": 300})
    untrained = BIQL("MlpPolicy", None, pendulum_random, **{**SMALL, "reference_steps": 1})
    model.fit_boundary_generator()
    untrained.fit_boundary_generator()
    batch = model.replay_buffer.sample(512)
    fitted = [m.reference_network.actor.log_prob(batch.observations, batch.actions).mean() for m in (model, untrained)]
    assert float(fitted[0]) > float(fitted[1]) + 0.1, fitted


def test_references_and_settings_it_cannot_use_are_refused_before_any_work(pendulum_random):
    with pytest.raises(ValueError, match="state-dependent log std"):
        BIQL("MlpPolicy", None, "no/such/dataset-v0", policy_kwargs=dict(state_dependent_std=False))
    with pytest.raises(ValueError, match="not a form the actor of BIQL takes"):
        BIQL("MlpPolicy", None, "no/such/dataset-v0", boundary_entropy_estimator="quadrature")
    cql = CQL("MlpPolicy", None, pendulum_random, policy_kwargs=dict(net_arch=[8]), batch_size=8)
    with pytest.raises(ValueError, match="IQL's Gaussian actor with a state-dependent spread"):
        BIQL("MlpPolicy", None, pendulum_random, reference_policy=cql)
    iql = IQL("MlpPolicy", None, pendulum_random, policy_kwargs=dict(net_arch=[8]), batch_size=8)
    with pytest.raises(ValueError, match="the given IQL's is not"):
        BIQL("MlpPolicy", None, pendulum_random, reference_policy=iql)
    with pytest.raises(FileNotFoundError, match="neither 'iql' nor 'bc'"):
        BIQL("MlpPolicy", None, pendulum_random, reference_policy="cql")


def test_a_given_biql_is_a_reference_and_its_file_is_told_apart(pendulum_random, tmp_path):
    from sb3_bcql.common.loading import saved_algorithm, saved_data
    from sb3_bcql.common.offline import OfflineAlgorithm

    first = BIQL("MlpPolicy", None, pendulum_random, **SMALL).learn(5)
    first.save(tmp_path / "first.zip")
    assert saved_algorithm(saved_data(tmp_path / "first.zip"), OfflineAlgorithm) == "BIQL"
    second = BIQL("MlpPolicy", None, pendulum_random, **{**SMALL, "reference_policy": str(tmp_path / "first.zip")})
    second.fit_boundary_generator()
    obs = th.as_tensor(np.zeros((4, 3), np.float32))
    ours = first.policy.actor.get_action_dist_params(first.policy.obs_normalizer(obs))[1]
    theirs = second.reference_network.actor.get_action_dist_params(second.reference_network.obs_normalizer(obs))[1]
    th.testing.assert_close(ours, theirs)  # the reference is the saved BIQL's policy
