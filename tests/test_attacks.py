"""Adversarial observation attacks: the ball, the attacks' effect, epsilon 0, seeds, the sweep."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_bcql import CQL, evaluate_robustness, plot_attack_sweep
from sb3_bcql.common.data import load_transitions
from sb3_bcql.evaluation import AdversarialObservation, ObservationAttack, attack_sweep, dataset_observation_std
from sb3_bcql.evaluation.attacks import sweep_curves


@pytest.fixture(scope="module")
def trained(pendulum_random):
    model = CQL("MlpPolicy", None, pendulum_random, batch_size=64, policy_kwargs={"net_arch": [32, 32]}, seed=0)
    return model.learn(300)


@pytest.fixture(scope="module")
def states(pendulum_random):
    observations = load_transitions(pendulum_random).observations
    return observations[np.random.default_rng(0).choice(len(observations), 256, replace=False)].astype(np.float64)


@pytest.fixture(scope="module")
def std(pendulum_random):
    return dataset_observation_std(pendulum_random)


def attacked(model, std, attack, solver="first_order", epsilon=0.2, seed=0):  # type: ignore[no-untyped-def]
    return AdversarialObservation(gym.make("Pendulum-v1"), model, epsilon, attack, std=std, solver=solver, seed=seed)


def fooled_q(model, states, deltas):  # type: ignore[no-untyped-def]
    """The model's min-critic value at the true states of the action its policy takes at the attacked states."""
    with th.no_grad():
        policy = model.policy
        true = th.as_tensor(states, dtype=th.float32)
        actions = policy.actor(policy.obs_normalizer(true + th.as_tensor(deltas, dtype=th.float32)), deterministic=True)
        return th.cat(policy.critic(policy.obs_normalizer(true), actions), dim=1).min(dim=1).values.mean().item()


@pytest.mark.parametrize(
    ("attack", "solver"),
    [("random", "first_order"), ("action_diff", "first_order"), ("min_q", "first_order"), ("min_q", "zero_order")],
)
def test_every_coordinate_of_delta_stays_in_the_ball(trained, states, std, attack, solver):
    wrapper = attacked(trained, std, attack, solver, epsilon=0.15)
    deltas = wrapper.choose_delta(states)
    assert deltas.shape == states.shape
    assert np.all(np.abs(deltas) <= 0.15 * std + 1e-6)
    seen = wrapper.observation(states[0].astype(np.float32))
    np.testing.assert_allclose(seen - states[0], wrapper.last_delta, atol=1e-6)
    assert np.all(np.abs(wrapper.last_delta) <= 0.15 * std + 1e-6)
    if solver == "first_order" and attack != "random":  # sign gradient steps end at the ball's corners mostly
        assert np.mean(np.isclose(np.abs(deltas), 0.15 * std, rtol=1e-4)) > 0.5


@pytest.mark.parametrize("solver", ["first_order", "zero_order"])
def test_min_q_lowers_the_attackers_value_below_random_noise(trained, states, std, solver):
    random = fooled_q(trained, states, attacked(trained, std, "random").choose_delta(states))
    min_q = fooled_q(trained, states, attacked(trained, std, "min_q", solver).choose_delta(states))
    assert min_q < random


def test_action_diff_moves_the_action_more_than_random_noise(trained, states, std):
    def moved(deltas):  # type: ignore[no-untyped-def]
        with th.no_grad():
            policy = trained.policy
            true = th.as_tensor(states, dtype=th.float32)
            act = lambda obs: policy.actor(policy.obs_normalizer(obs), deterministic=True)  # noqa: E731
            return (act(true + th.as_tensor(deltas, dtype=th.float32)) - act(true)).abs().mean().item()

    random = moved(attacked(trained, std, "random").choose_delta(states))
    assert moved(attacked(trained, std, "action_diff").choose_delta(states)) > random


def test_epsilon_zero_is_the_unperturbed_evaluation_exactly(trained):
    perturbations = {
        "none": None,
        "min_q 0": ObservationAttack("min_q", 0.0),
        "random 0": ObservationAttack("random", 0.0),
    }
    result = evaluate_robustness(trained, "Pendulum-v1", perturbations, n_eval_episodes=2, seed=3)
    returns = [list(row.returns) for row in result.rows.values()]
    assert returns[0] == returns[1] == returns[2]


def test_seeds_reproduce_and_differ(trained, states, std):
    for attack in ("random", "min_q"):
        first = attacked(trained, std, attack, seed=5).choose_delta(states[:16])
        again = attacked(trained, std, attack, seed=5).choose_delta(states[:16])
        other = attacked(trained, std, attack, seed=6).choose_delta(states[:16])
        np.testing.assert_array_equal(first, again)
        assert not np.array_equal(first, other) or attack == "min_q"  # PGD may converge to the same corners
    reseeded = []
    for construction_seed in (1, 2):  # reset(seed=...) re-seeds the attack, whatever it was built with
        wrapper = attacked(trained, std, "random", seed=construction_seed)
        wrapper.reset(seed=9)
        reseeded.append(wrapper.choose_delta(states[:4]))
    np.testing.assert_array_equal(*reseeded)


def test_the_sweep_attacks_each_evaluated_model_or_one_fixed_attacker(trained, pendulum_random, std, tmp_path):
    other = CQL("MlpPolicy", None, pendulum_random, batch_size=64, policy_kwargs={"net_arch": [32, 32]}, seed=1)
    sweep = attack_sweep(("random", "min_q"), (0.0, 0.1, 0.3), std=std, seed=0, steps=3)
    assert list(sweep) == ["none", "random 0.1", "random 0.3", "min_q 0.1", "min_q 0.3"]
    results = {
        "white-box": evaluate_robustness(trained, "Pendulum-v1", sweep, n_eval_episodes=1, seed=0),
        "fixed attacker": evaluate_robustness(
            trained, "Pendulum-v1", attack_sweep(("min_q",), (0.3,), attacker=other, std=std), n_eval_episodes=1
        ),
    }
    env = sweep["min_q 0.3"](gym.make("Pendulum-v1"), trained)
    assert env.victim is trained and env.attacker is trained and env.steps == 3
    fixed = attack_sweep(("min_q",), (0.3,), attacker=other, std=std)["min_q 0.3"](gym.make("Pendulum-v1"), trained)
    assert fixed.victim is trained and fixed.attacker is other
    assert sweep_curves(list(results["white-box"].rows)) == {
        "random": [(0.0, "none"), (0.1, "random 0.1"), (0.3, "random 0.3")],
        "min_q": [(0.0, "none"), (0.1, "min_q 0.1"), (0.3, "min_q 0.3")],
    }
    ax = plot_attack_sweep(results, output=tmp_path / "sweep.png")
    assert len(ax.get_lines()) >= 3 and (tmp_path / "sweep.png").stat().st_size > 0


def test_bad_attacks_are_refused(trained, std):
    env = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match="`attack`"):
        AdversarialObservation(env, trained, 0.1, "fgsm")
    with pytest.raises(ValueError, match="`epsilon`"):
        AdversarialObservation(env, trained, -0.1)
    with pytest.raises(ValueError, match="`std`"):
        AdversarialObservation(env, trained, 0.1, std=np.ones(5))
    with pytest.raises(TypeError, match="policy has an actor"):
        AdversarialObservation(env, object(), 0.1, "min_q")
    with pytest.raises(ValueError, match="`solver`"):
        attack_sweep(("min_q",), (0.1,), solver="adam")["min_q 0.1"](env, trained)
