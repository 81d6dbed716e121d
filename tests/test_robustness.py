"""Perturbation wrappers and the robustness evaluation."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from conftest import PENDULUM_REF

from sb3_bcql import CQL, RobustnessResult, evaluate_robustness, plot_robustness
from sb3_bcql.evaluation import ActuatorNoise, InitialStateNoise, ObservationNoise, RandomPush, dataset_observation_std


def rollout(env: gym.Env, actions: np.ndarray, seed: int):
    obs, _ = env.reset(seed=seed)
    observations, rewards, infos = [obs], [], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), infos


ACTIONS = np.random.default_rng(0).uniform(-1, 1, size=(40, 1)) * 0.5


def test_observation_noise_changes_only_what_the_agent_sees():
    clean_obs, clean_rewards, _ = rollout(gym.make("Pendulum-v1"), ACTIONS * 4, seed=1)
    std = np.array([1.0, 0.5, 2.0])
    noisy_env = ObservationNoise(gym.make("Pendulum-v1"), scale=0.3, std=std)
    noisy_obs, noisy_rewards, _ = rollout(noisy_env, ACTIONS * 4, seed=1)
    np.testing.assert_array_equal(noisy_rewards, clean_rewards)  # the dynamics are untouched
    assert noisy_obs.dtype == clean_obs.dtype
    noise = noisy_obs - clean_obs
    assert np.all(noise != 0)
    # the noise has the asked std per dimension (41 draws: within 40% of 0.3 * std)
    np.testing.assert_allclose(noise.std(axis=0), 0.3 * std, rtol=0.4)
    again, _, _ = rollout(noisy_env, ACTIONS * 4, seed=1)  # reset(seed) re-seeds the noise
    np.testing.assert_array_equal(again, noisy_obs)
    other, _, _ = rollout(noisy_env, ACTIONS * 4, seed=2)
    assert not np.allclose(other[0], noisy_obs[0])
    zero, _, _ = rollout(ObservationNoise(gym.make("Pendulum-v1"), scale=0.0), ACTIONS * 4, seed=1)
    np.testing.assert_array_equal(zero, clean_obs)


def test_dataset_std_is_the_unit(pendulum_random):
    std = dataset_observation_std(pendulum_random)
    observations = np.concatenate([episode.observations for episode in pendulum_random.iterate_episodes()])
    np.testing.assert_allclose(std, observations.std(axis=0), rtol=1e-5)
    with pytest.raises(ValueError, match="`std` has shape"):
        ObservationNoise(gym.make("Pendulum-v1"), scale=0.1, std=np.ones(2))


def test_initial_state_noise_moves_only_the_start():
    clean = gym.make("InvertedPendulum-v5")
    clean.reset(seed=3)
    qpos0, qvel0 = clean.unwrapped.data.qpos.copy(), clean.unwrapped.data.qvel.copy()
    env = InitialStateNoise(gym.make("InvertedPendulum-v5"), qpos_scale=0.05, qvel_scale=0.0)
    obs, _ = env.reset(seed=3)
    data = env.unwrapped.data
    assert np.all(data.qpos != qpos0)
    np.testing.assert_allclose(data.qvel, qvel0)  # qvel_scale = 0: velocities unchanged
    np.testing.assert_allclose(obs, np.concatenate([data.qpos, data.qvel]))  # the observation is the new state
    assert np.abs(data.qpos - qpos0).max() < 0.05 * 5
    obs_again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs_again, obs)
    # after the reset, the dynamics are the env's own: the same action from the same state gives the same step
    reference = gym.make("InvertedPendulum-v5")
    reference.reset(seed=0)
    reference.unwrapped.set_state(data.qpos.copy(), data.qvel.copy())
    np.testing.assert_allclose(env.step(np.array([0.1]))[0], reference.step(np.array([0.1]))[0])
    with pytest.raises(TypeError, match="needs a Gymnasium MuJoCo env"):
        InitialStateNoise(gym.make("Pendulum-v1"), qpos_scale=0.1)


def test_random_push_kicks_the_velocities_at_the_asked_rate():
    actions = np.zeros((200, 1))
    clean_obs, _, _ = rollout(gym.make("InvertedPendulum-v5"), actions[:5], seed=4)
    never = RandomPush(gym.make("InvertedPendulum-v5"), scale=1.0, probability=0.0)
    never_obs, _, never_infos = rollout(never, actions[:5], seed=4)
    np.testing.assert_array_equal(never_obs, clean_obs)
    assert not any(info["pushed"] for info in never_infos)

    env = RandomPush(gym.make("InvertedPendulum-v5", reset_noise_scale=0.0), scale=0.5, probability=0.3, dofs=[0])
    pushed = []
    for episode in range(20):
        _, _, infos = rollout(env, actions, seed=episode)
        pushed += [info["pushed"] for info in infos]
    assert 0.2 < np.mean(pushed) < 0.4  # measured 0.312 over these 516 steps (binomial std 0.02)
    # a push changes the pushed dof's velocity only
    env.reset(seed=0)
    env.probability = 1.0
    before = env.unwrapped.data.qvel.copy()
    env.unwrapped.set_state(env.unwrapped.data.qpos.copy(), before)
    clean = gym.make("InvertedPendulum-v5", reset_noise_scale=0.0)
    clean.reset(seed=0)
    pushed_obs = env.step(np.zeros(1))[0]
    clean_obs = clean.step(np.zeros(1))[0]
    assert pushed_obs[2] != pytest.approx(clean_obs[2])  # the cart velocity (dof 0) was kicked
    with pytest.raises(ValueError, match="`dofs` must index"):
        RandomPush(gym.make("InvertedPendulum-v5"), scale=1.0, dofs=[5])


def test_action_noise_perturbs_within_bounds():
    class Recorder(gym.Wrapper):
        def step(self, action):  # type: ignore[no-untyped-def]
            self.last = np.array(action)
            return self.env.step(action)

    recorder = Recorder(gym.make("Pendulum-v1"))
    env = ActuatorNoise(recorder, scale=0.5, seed=0)
    env.reset(seed=0)
    seen = []
    for _ in range(200):
        env.step(np.array([1.9]))
        seen.append(recorder.last[0])
    seen = np.array(seen)
    assert seen.max() <= 2.0 and seen.min() >= -2.0  # clipped to Pendulum's [-2, 2]
    assert 0.4 < np.std(seen) < 1.0 and np.mean(seen < 1.9) > 0.4  # noise of std 0.5 * 2 before clipping
    off = ActuatorNoise(recorder, scale=0.5, probability=0.0)
    off.reset(seed=0)
    off.step(np.array([0.3]))
    assert recorder.last[0] == pytest.approx(0.3)


@pytest.fixture(scope="module")
def tiny_model(pendulum_random):
    return CQL("MlpPolicy", None, dataset=pendulum_random, policy_kwargs=dict(net_arch=[16]), seed=0).learn(20)


def test_evaluate_robustness_table(tiny_model, pendulum_random, tmp_path):
    std = dataset_observation_std(pendulum_random)
    perturbations = {
        "none": None,
        "obs 0.5": functools.partial(ObservationNoise, scale=0.5, std=std),
        "actions 0.5": functools.partial(ActuatorNoise, scale=0.5),
    }
    result = evaluate_robustness(tiny_model, "Pendulum-v1", perturbations, n_eval_episodes=2, seed=5)
    assert isinstance(result, RobustnessResult) and list(result.rows) == list(perturbations)
    table = result.table()
    assert [row["perturbation"] for row in table] == ["none", "obs 0.5", "actions 0.5"]
    assert all(row["episodes"] == 2 for row in table)
    for row, evaluation in zip(table, result.rows.values(), strict=True):
        assert row["normalized_mean"] == pytest.approx(
            float(np.mean(100 * (evaluation.returns - PENDULUM_REF[0]) / (PENDULUM_REF[1] - PENDULUM_REF[0])))
        )
    assert len({row["return_mean"] for row in table}) == 3  # each perturbation changed the episodes
    # the unperturbed row is exactly a plain evaluation with the same seed
    from sb3_bcql import evaluate_normalized

    plain = evaluate_normalized(tiny_model, "Pendulum-v1", n_eval_episodes=2, seed=5)
    np.testing.assert_allclose(result.rows["none"].returns, plain.returns)
    again = evaluate_robustness(tiny_model, None, perturbations, n_eval_episodes=2, seed=5)  # the dataset's env
    np.testing.assert_allclose(again.rows["obs 0.5"].returns, result.rows["obs 0.5"].returns)
    assert "| obs 0.5 |" in result.to_markdown()
    ax = plot_robustness({"cql": result, "cql again": again}, {"none": 0, "obs 0.5": 0.5, "actions 0.5": 1.0})
    assert len(ax.lines) >= 2
    plot_robustness({"cql": result}, output=tmp_path / "robust.png")
    assert (tmp_path / "robust.png").stat().st_size > 1000


def test_evaluate_robustness_bad_input(tiny_model):
    with pytest.raises(ValueError, match="`perturbations` is empty"):
        evaluate_robustness(tiny_model, "Pendulum-v1", {})
    with pytest.raises(TypeError, match="must be a callable wrapping an env"):
        evaluate_robustness(tiny_model, "Pendulum-v1", {"obs": 0.3})
    with pytest.raises(TypeError, match="a function making a fresh env"):
        evaluate_robustness(tiny_model, gym.make("Pendulum-v1"), {"none": None})


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.1])
def test_perturbation_scales_must_be_finite_and_non_negative(bad):
    with pytest.raises(ValueError, match="`scale` must be a finite number >= 0"):
        ObservationNoise(gym.make("Pendulum-v1"), scale=bad)
    with pytest.raises(ValueError, match="`scale` must be a finite number >= 0"):
        ActuatorNoise(gym.make("Pendulum-v1"), scale=bad)
    with pytest.raises(ValueError, match="`qpos_scale` must be a finite number >= 0"):
        InitialStateNoise(gym.make("InvertedPendulum-v5"), qpos_scale=bad)
    with pytest.raises(ValueError, match="`scale` must be a finite number >= 0"):
        RandomPush(gym.make("InvertedPendulum-v5"), scale=bad)
    with pytest.raises(ValueError, match="`std` must be finite"):
        ObservationNoise(gym.make("Pendulum-v1"), scale=0.1, std=np.array([1.0, bad, 1.0]))


def test_initial_state_shift_starts_every_episode_at_the_chosen_joint_position():
    from sb3_bcql.evaluation import InitialStateShift

    env = InitialStateShift(gym.make("InvertedPendulum-v5"), index=0, value=0.5)
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        assert obs[0] == pytest.approx(0.5) and abs(obs[1]) < 0.02  # the cart moved; the pole as the env drew it
    with pytest.raises(ValueError, match="joint positions"):
        InitialStateShift(gym.make("InvertedPendulum-v5"), index=5, value=0.0)
