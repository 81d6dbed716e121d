"""From SB3 agents to datasets and back: the recorder, the replay-buffer converter and the export to SB3."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import minari
import numpy as np
import pytest
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

from sb3_bcql import BCQL, BIQL, CQL, IQL, TD3BC, CalQL
from sb3_bcql.common.data import load_transitions
from sb3_bcql.datasets import record_dataset, replay_buffer_to_dataset
from sb3_bcql.datasets.__main__ import main as datasets_main
from sb3_bcql.export import export_sb3

#: a short time limit, so that a few hundred steps hold episodes that terminate and episodes that are cut
LIMIT = 25


def short_env(limit: int = LIMIT) -> gym.Env:
    return gym.make("InvertedPendulum-v5", max_episode_steps=limit)


def linear_policy(obs: np.ndarray) -> np.ndarray:
    """A deterministic policy that lets the pole fall on some episodes and balances it on others."""
    return np.clip(2.0 * obs[..., 1:2] + 5.0 * obs[..., 0:1], -3.0, 3.0).astype(np.float32)


def hand_stepped(n_envs: int, n_steps: int, seed: int, limit: int = LIMIT) -> list[dict]:
    """Each env stepped by hand with the policy, its episodes in the order the VecEnv's steps end them."""
    envs = [short_env(limit) for _ in range(n_envs)]
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    running = [dict(obs=[o], act=[], term=False) for o in obs]
    ended: list[dict] = []
    kept = 0
    while kept < n_steps:
        for i, env in enumerate(envs):
            if kept == n_steps:
                break
            action = linear_policy(obs[i][None])[0]
            obs[i], _, terminated, truncated, _ = env.step(action)
            running[i]["act"].append(action)
            running[i]["obs"].append(obs[i])
            kept += 1
            if terminated or truncated:
                running[i]["term"] = terminated
                ended.append(running[i])
                obs[i] = env.reset()[0]
                running[i] = dict(obs=[obs[i]], act=[], term=False)
    return ended + [episode for episode in running if episode["act"]]


def test_vec_env_record_matches_hand_stepped_episodes():
    n_envs, n_steps, seed = 4, 303, 3
    venv = DummyVecEnv([short_env for _ in range(n_envs)])
    dataset = record_dataset(linear_policy, venv, n_steps, "test/bridge/vec-v0", seed=seed, progress=False)
    expected = hand_stepped(n_envs, n_steps, seed)
    episodes = list(dataset.iterate_episodes())
    assert dataset.total_steps == n_steps
    assert len(episodes) == len(expected)
    assert {e["term"] for e in expected} == {True, False}, "the record needs episodes that terminate and that are cut"
    for got, want in zip(episodes, expected):
        np.testing.assert_allclose(got.observations, np.asarray(want["obs"]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.actions, np.asarray(want["act"]), rtol=0, atol=1e-7)
        assert bool(got.terminations[-1]) == want["term"]
        assert bool(got.truncations[-1]) == (not want["term"])
        assert not got.terminations[:-1].any() and not got.truncations[:-1].any()
    assert dataset.recover_environment().spec.id == "InvertedPendulum-v5"
    meta = dataset.storage.metadata
    assert meta["ref_max_score"] == 1000.0 and meta["ref_min_score"] > 0  # the builder's references


def test_record_sb3_agent_with_noise_epsilon_and_wrappers(minari_root, tmp_path):
    agent = SAC("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs=dict(net_arch=[8]))
    agent.save(tmp_path / "sac")
    command = ["record", str(tmp_path / "sac.zip"), "--env", "Pendulum-v1", "--id", "test/bridge/cli-v0"]
    datasets_main([*command, "--steps", "50", "--n-envs", "2", "--noise", "0.1", "--seed", "0", "--quiet"])
    from_cli = minari.load_dataset("test/bridge/cli-v0")
    assert from_cli.total_steps == 50 and from_cli.total_episodes == 2  # two envs, each cut at the budget
    plain = record_dataset(agent, "Pendulum-v1", 400, "test/bridge/sac-v0", deterministic=True, seed=1, progress=False)
    noisy = record_dataset(
        agent,
        gym.make("Pendulum-v1"),
        400,
        "test/bridge/sac-noisy-v0",
        deterministic=True,
        action_noise=NormalActionNoise(np.zeros(1), 0.5 * np.ones(1)),
        epsilon=0.3,
        seed=1,
        progress=False,
    )
    first, second = load_transitions(plain), load_transitions(noisy)
    assert first.n_steps == second.n_steps == 400
    assert not np.allclose(first.actions, second.actions)
    assert np.abs(second.actions).max() <= 2.0  # noisy actions stay inside Pendulum's bounds
    # the same seed records the same data
    again = record_dataset(
        agent, "Pendulum-v1", 400, "test/bridge/sac-again-v0", deterministic=True, seed=1, progress=False
    )
    np.testing.assert_array_equal(load_transitions(again).observations, first.observations)

    # under a VecNormalize the agent sees normalised observations, and the dataset holds the env's own
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2), training=False)
    venv.obs_rms.mean[:] = 5.0
    seen: list[np.ndarray] = []

    def watching(obs: np.ndarray) -> np.ndarray:
        seen.append(obs.copy())
        return np.zeros((len(obs), 1), dtype=np.float32)

    normalised = record_dataset(watching, venv, 40, "test/bridge/normalised-v0", seed=2, progress=False)
    recorded = next(normalised.iterate_episodes()).observations
    np.testing.assert_allclose((recorded[:, :2] ** 2).sum(1), 1.0, atol=1e-5)  # cos and sin: the raw values
    assert np.all(seen[0] < -1.0)  # the agent's view: shifted by the mean of 5

    # frame-stacked observations (which Minari's own recorder cannot take) are kept as the agent sees them
    stacked = VecFrameStack(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), n_stack=3)
    with pytest.warns(UserWarning, match="The dataset records no env"):
        frames = record_dataset(
            lambda obs: np.zeros((len(obs), 1), dtype=np.float32), stacked, 30, "test/bridge/stacked-v0", progress=False
        )
    assert frames.env_spec is None  # Pendulum-v1's observations are not these: opening it would refuse it
    episode = next(frames.iterate_episodes())
    assert episode.observations.shape == (31, 9)
    np.testing.assert_array_equal(episode.observations[1, :6], episode.observations[0, 3:])  # the stack shifts


def test_record_refuses_bad_input_before_rolling_out(minari_root):
    calls: list[int] = []

    def counting(obs):
        calls.append(1)
        return np.zeros((len(obs), 1), dtype=np.float32)

    record_dataset(counting, "Pendulum-v1", 10, "test/bridge/kept-v0", progress=False)
    calls.clear()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        record_dataset(counting, "Pendulum-v1", 10, "test/bridge/kept-v0", progress=False)
    assert minari.load_dataset("test/bridge/kept-v0").total_steps == 10
    with pytest.raises(ValueError, match="epsilon"):
        record_dataset(counting, "Pendulum-v1", 10, "test/bridge/other-v0", epsilon=1.5)
    with pytest.raises(ValueError, match="Discrete actions use `epsilon`"):
        record_dataset(counting, "CartPole-v1", 10, "test/bridge/other-v0", action_noise=0.1)
    with pytest.raises(Exception, match="not a dataset id"):
        record_dataset(counting, "Pendulum-v1", 10, "../escape")
    with pytest.raises(TypeError, match="SB3 model or policy"):
        record_dataset(42, "Pendulum-v1", 10, "test/bridge/other-v0")  # type: ignore[arg-type]
    assert not calls
    replaced = record_dataset(counting, "Pendulum-v1", 20, "test/bridge/kept-v0", overwrite=True, progress=False)
    assert replaced.total_steps == 20


def test_record_discrete_actions(minari_root):
    dataset = record_dataset(
        lambda obs: (obs[:, 2] > 0).astype(np.int64), "CartPole-v1", 200, "test/bridge/cartpole-v0", seed=0,
        epsilon=0.1, progress=False,
    )  # fmt: skip
    actions = np.concatenate([episode.actions for episode in dataset.iterate_episodes()])
    assert set(np.unique(actions)) <= {0, 1} and dataset.total_steps == 200


def fill_buffer(n_envs: int, n_steps: int, seed: int, buffer_size: int) -> tuple[ReplayBuffer, list[dict]]:
    """A replay buffer filled as SB3's off-policy loop fills it (actions scaled, timeouts marked, the true final
    observation as the next observation of a done step), and the episodes the rollout had."""
    env = short_env()
    space = env.action_space
    buffer = ReplayBuffer(buffer_size, env.observation_space, space, n_envs=n_envs, handle_timeout_termination=True)
    venv = DummyVecEnv([short_env for _ in range(n_envs)])
    venv.seed(seed)
    obs = venv.reset()
    for _ in range(n_steps):
        actions = linear_policy(obs)
        new_obs, rewards, dones, infos = venv.step(actions)
        next_obs = new_obs.copy()
        for i, done in enumerate(dones):
            if done:
                next_obs[i] = infos[i]["terminal_observation"]
        scaled = 2.0 * (actions - space.low) / (space.high - space.low) - 1.0
        buffer.add(obs, next_obs, scaled, rewards, dones, infos)
        obs = new_obs
    return buffer, hand_stepped(n_envs, n_envs * n_steps, seed)


def test_replay_buffer_round_trips_into_the_same_episodes(minari_root, tmp_path):
    buffer, expected = fill_buffer(n_envs=2, n_steps=150, seed=3, buffer_size=400)
    assert buffer.timeouts.any() and (buffer.dones.astype(bool) & ~buffer.timeouts.astype(bool)).any()
    dataset = replay_buffer_to_dataset(buffer, "test/bridge/replay-v0", "InvertedPendulum-v5")
    episodes = list(dataset.iterate_episodes())
    assert dataset.total_steps == 300 and len(episodes) == len(expected)
    for got, want in zip(episodes, expected):
        np.testing.assert_allclose(got.observations, np.asarray(want["obs"]), atol=1e-6)
        np.testing.assert_allclose(got.actions, np.asarray(want["act"]), atol=1e-5)  # back in the env's units
        assert bool(got.terminations[-1]) == want["term"] and bool(got.truncations[-1]) == (not want["term"])

    # the file SB3 saves (as rl_zoo3's --save-replay-buffer does), and its command line
    from stable_baselines3.common.save_util import save_to_pkl

    save_to_pkl(tmp_path / "replay_buffer.pkl", buffer)
    datasets_main(
        ["from-replay-buffer", str(tmp_path / "replay_buffer.pkl"), "--env", "InvertedPendulum-v5", "--id",
         "test/bridge/replay-file-v0"]
    )  # fmt: skip
    from_file = minari.load_dataset("test/bridge/replay-file-v0")
    np.testing.assert_array_equal(load_transitions(from_file).observations, load_transitions(dataset).observations)


def test_real_sac_buffer_has_the_monitors_episodes(minari_root):
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(short_env())
    agent = SAC("MlpPolicy", env, learning_starts=400, buffer_size=1000, seed=0, policy_kwargs=dict(net_arch=[8]))
    agent.learn(400)
    dataset = replay_buffer_to_dataset(agent.replay_buffer, "test/bridge/sac-replay-v0", env)
    lengths = [len(episode.rewards) for episode in dataset.iterate_episodes()]
    monitored = env.get_episode_lengths()
    assert lengths[: len(monitored)] == monitored and sum(lengths) == 400
    returns = [float(episode.rewards.sum()) for episode in dataset.iterate_episodes()]
    np.testing.assert_allclose(returns[: len(monitored)], env.get_episode_rewards(), rtol=1e-6)


def test_replay_buffer_refusals(minari_root, tmp_path):
    buffer, _ = fill_buffer(n_envs=1, n_steps=120, seed=1, buffer_size=100)
    assert buffer.full
    with pytest.raises(ValueError, match="wrote over its oldest transitions"):
        replay_buffer_to_dataset(buffer, "test/bridge/wrapped-v0", "InvertedPendulum-v5")
    kept = replay_buffer_to_dataset(buffer, "test/bridge/wrapped-v0", "InvertedPendulum-v5", wrapped="drop-first")
    assert 0 < kept.total_steps < 100
    assert not (tmp_path / "missing.pkl").exists()
    with pytest.raises(FileNotFoundError, match="No replay buffer"):
        replay_buffer_to_dataset(tmp_path / "missing.pkl", "test/bridge/none-v0", "InvertedPendulum-v5")
    with pytest.raises(ValueError, match="observations have shape"):
        replay_buffer_to_dataset(buffer, "test/bridge/none-v0", "Pendulum-v1", wrapped="drop-first")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        replay_buffer_to_dataset(buffer, "test/bridge/wrapped-v0", "InvertedPendulum-v5", wrapped="drop-first")
    env = short_env()
    memory = ReplayBuffer(50, env.observation_space, env.action_space, optimize_memory_usage=True,
                          handle_timeout_termination=False)  # fmt: skip
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        replay_buffer_to_dataset(memory, "test/bridge/none-v0", env)
    unmarked = ReplayBuffer(50, env.observation_space, env.action_space, handle_timeout_termination=False)
    unmarked.add(*[np.zeros((1, 4))] * 2, np.zeros((1, 1)), np.zeros(1), np.ones(1), [{}])
    with pytest.raises(ValueError, match="dones_are"):
        replay_buffer_to_dataset(unmarked, "test/bridge/none-v0", env)
    raw = ReplayBuffer(50, env.observation_space, env.action_space)
    raw.add(*[np.zeros((1, 4))] * 2, np.full((1, 1), 2.5), np.zeros(1), np.ones(1), [{}])
    with pytest.raises(ValueError, match="actions_scaled=False"):
        replay_buffer_to_dataset(raw, "test/bridge/none-v0", env)
    assert "test/bridge/none-v0" not in minari.list_local_datasets()


@pytest.fixture(scope="module")
def pendulum_models(pendulum_random):
    """A few steps of each exportable algorithm on the Pendulum data (the export is exact at any step)."""
    models = {}
    settings = dict(dataset=pendulum_random, batch_size=64, seed=0, policy_kwargs=dict(net_arch=[32, 32]))
    for cls in (CQL, CalQL, IQL, TD3BC):
        models[cls.__name__] = cls("MlpPolicy", None, **settings).learn(50)
    models["CQL-raw"] = CQL("MlpPolicy", None, normalize_observations=False, **settings).learn(50)
    bcql = BCQL("MlpPolicy", None, reference_policy=models["CQL"], generator_steps=10, **settings)
    models["BCQL"] = bcql.learn(20)
    biql = BIQL("MlpPolicy", None, reference_policy="bc", reference_steps=20, generator_steps=10, **settings)
    models["BIQL"] = biql.learn(20)  # IQL's Gaussian with a state-dependent spread
    return models


@pytest.mark.parametrize(
    ("name", "exported_class"),
    [("CQL", SAC), ("CQL-raw", SAC), ("CalQL", SAC), ("BCQL", SAC), ("IQL", SAC), ("BIQL", SAC), ("TD3BC", TD3)],
)
def test_export_plays_the_models_deterministic_actions(
    pendulum_models, pendulum_random, tmp_path, name, exported_class
):
    model = pendulum_models[name]
    normalised = not np.allclose(model.policy.obs_normalizer.std.numpy(), 1.0)
    assert normalised == (name != "CQL-raw")  # a normalisation to fold in, or none
    path = export_sb3(model, tmp_path / "exported")
    assert path.name == "exported.zip"
    loaded = exported_class.load(path, device="cpu")
    assert type(loaded.policy) is type(exported_class("MlpPolicy", "Pendulum-v1").policy)
    raw = load_transitions(pendulum_random).observations[:256]
    wide = raw * 3.0  # far from the data: the folded map is affine everywhere
    for obs in (raw, wide):
        np.testing.assert_allclose(
            loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], atol=1e-5
        )
    if name != "TD3BC":  # the critics come along: the same Q-values
        import torch as th

        obs_t = th.as_tensor(raw[:16], dtype=th.float32)
        actions = th.rand(16, 1) * 2 - 1
        ours = model.critic(model.policy.normalize_observations(obs_t), actions)
        theirs = loaded.critic(obs_t, actions)
        for q_ours, q_theirs in zip(ours, theirs):
            np.testing.assert_allclose(q_theirs.detach().numpy(), q_ours.detach().numpy(), atol=1e-4)
    # SB3's own loop continues it online
    loaded.set_env(gym.make("Pendulum-v1"))
    loaded.learn(20)


def test_export_refusals_and_rl_zoo_enjoy(pendulum_models, tmp_path):
    model = pendulum_models["CQL"]
    existing = tmp_path / "kept.zip"
    existing.write_bytes(b"keep me")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        export_sb3(model, existing)
    assert existing.read_bytes() == b"keep me"
    with pytest.raises(ValueError, match="Discrete action space"):
        export_sb3(model, tmp_path / "other.zip", env="CartPole-v1")
    with pytest.raises(ValueError, match="does not match"):
        export_sb3(model, tmp_path / "other.zip", env="InvertedPendulum-v5")
    with pytest.raises(FileNotFoundError):
        export_sb3(tmp_path / "no-such-model.zip", tmp_path / "other.zip")
    assert not (tmp_path / "other.zip").exists()
    # the export as rl_zoo3 finds a run: logs/sac/<env>_1/<env>.zip, played by its enjoy script
    model.save(tmp_path / "cql")
    subprocess.run(
        [sys.executable, "-m", "sb3_bcql.export", str(tmp_path / "cql.zip"),
         str(tmp_path / "logs/sac/Pendulum-v1_1/Pendulum-v1.zip"), "--env", "Pendulum-v1"],
        check=True,
    )  # fmt: skip
    played = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "sac", "--env", "Pendulum-v1", "-f", str(tmp_path / "logs"),
         "--exp-id", "1", "-n", "210", "--no-render", "--deterministic"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert "Episode Reward" in played.stdout or "Atari Episode Score" in played.stdout, played.stdout[-2000:]
