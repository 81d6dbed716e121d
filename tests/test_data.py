"""Datasets → transitions → buffer, and every bad input refused with a clear message."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest
import torch as th
from conftest import PENDULUM_REF, pendulum_buffers

from sb3_bcql import CQL, DatasetError
from sb3_bcql.common.buffers import OfflineReplayBuffer
from sb3_bcql.common.data import dataset_fingerprint, load_transitions, resolve_dataset
from sb3_bcql.datasets import d4rl_episodes, import_d4rl

SMALL = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=8, cql_n_actions=2, seed=0)


def test_transitions_round_trip(handmade):
    data = load_transitions(resolve_dataset("test/pendulum/handmade-v0"))
    assert data.n_steps == 12
    assert data.observations.dtype == np.float32 and data.observations.shape == (15, 3)
    obs, next_obs = data.step_observations, data.next_observations
    expected = [(e, t) for e, n in enumerate([4, 3, 5]) for t in range(n)]
    np.testing.assert_array_equal(obs[:, :2], expected)
    # next observation is the step after, within the same episode, across every boundary
    np.testing.assert_array_equal(next_obs[:, :2], [(e, t + 1) for e, t in expected])
    np.testing.assert_array_equal(data.terminations, [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(data.truncations, [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(data.rewards, [0, 1, 2, 3, 10, 11, 12, 20, 21, 22, 23, 24])
    np.testing.assert_array_equal(data.episode_starts, [0, 4, 7])


def test_buffer_samples_consistent_transitions(handmade):
    space = gym.make("Pendulum-v1")
    data = load_transitions(resolve_dataset(handmade))
    raw_actions = data.actions.copy()
    buffer = OfflineReplayBuffer(data, space.observation_space, space.action_space, device="cpu", seed=1)
    batch = buffer.sample(256)
    assert batch.observations.dtype == th.float32 and batch.actions.shape == (256, 1)
    episode, step = batch.observations[:, 0], batch.observations[:, 1]
    assert th.equal(batch.next_observations[:, 0], episode)
    assert th.equal(batch.next_observations[:, 1], step + 1)
    lengths = th.tensor([4, 3, 5])
    is_last = step == lengths[episode.long()] - 1
    terminal_episode = episode != 1
    assert th.equal(batch.dones.squeeze(1).bool(), is_last & terminal_episode)
    # actions are stored scaled from [-2, 2] to [-1, 1]
    np.testing.assert_allclose(np.unique(buffer.actions.numpy()), np.unique(raw_actions / 2.0), rtol=1e-6)


def test_buffer_sampling_is_seeded(handmade):
    space = gym.make("Pendulum-v1")

    def draw(seed):
        data = load_transitions(resolve_dataset(handmade))
        buf = OfflineReplayBuffer(data, space.observation_space, space.action_space, device="cpu", seed=seed)
        return buf.sample(32).observations

    assert th.equal(draw(3), draw(3))
    assert not th.equal(draw(3), draw(4))


def test_missing_dataset_id_names_root_and_build_command(minari_root):
    with pytest.raises(DatasetError) as info:
        CQL("MlpPolicy", None, dataset="local/hopper/medium-v0")
    message = str(info.value)
    assert "local/hopper/medium-v0" in message
    assert str(minari_root) in message
    assert "python -m sb3_bcql.datasets build" in message and "download=True" in message


def test_no_dataset_is_refused():
    with pytest.raises(DatasetError, match="needs `dataset=`"):
        CQL("MlpPolicy", "Pendulum-v1")


def test_dataset_path_and_object_accepted(handmade, minari_root):
    by_path = CQL("MlpPolicy", None, dataset=minari_root / "test/pendulum/handmade-v0", **SMALL)
    by_object = CQL("MlpPolicy", None, dataset=handmade, **SMALL)
    assert by_path.dataset_id == by_object.dataset_id == "test/pendulum/handmade-v0"
    assert by_path.replay_buffer.size() == 12


def _create(dataset_id, episodes, env="Pendulum-v1"):
    return minari.create_dataset_from_buffers(
        dataset_id, episodes, env=gym.make(env), author="t", author_email="t@t", code_permalink="t"
    )


def test_the_fingerprint_names_the_data_not_the_id(minari_root):
    spec = [(3, True), (4, False)]
    _create("test/pendulum/print-a-v0", pendulum_buffers(spec))
    _create("test/pendulum/print-b-v0", pendulum_buffers(spec))  # the same data under another id
    changed = pendulum_buffers(spec)
    changed[1].actions[2] += 0.01
    _create("test/pendulum/print-c-v0", changed)
    cut = pendulum_buffers([(3, True), (3, False)])  # one step fewer: other episode boundaries
    _create("test/pendulum/print-d-v0", cut)
    prints = [dataset_fingerprint(f"test/pendulum/print-{name}-v0") for name in "abcd"]
    assert prints[0] == prints[1] and len(prints[0]) == 16
    assert len(set(prints[1:])) == 3


def test_a_value_beyond_float32_is_refused_naming_it(minari_root):
    episodes = pendulum_buffers([(3, True), (4, False)])
    episodes[1].rewards[1] = 1e39  # finite in the file's float64, inf in the float32 buffer
    _create("test/pendulum/huge-v0", episodes)
    with pytest.raises(DatasetError, match=r"beyond float32's range .* `rewards` of episode 1 at step 1"):
        CQL("MlpPolicy", None, dataset="test/pendulum/huge-v0", **SMALL)


def test_nan_names_field_and_episode(minari_root):
    episodes = pendulum_buffers([(3, True), (4, False)])
    episodes[1].rewards[2] = np.nan
    _create("test/pendulum/nan-v0", episodes)
    with pytest.raises(DatasetError, match=r"`rewards` of episode 1 at step 2"):
        CQL("MlpPolicy", None, dataset="test/pendulum/nan-v0", **SMALL)
    episodes = pendulum_buffers([(3, True)])
    episodes[0].observations[1, 0] = np.inf
    _create("test/pendulum/inf-v0", episodes)
    with pytest.raises(DatasetError, match=r"`observations` of episode 0"):
        CQL("MlpPolicy", None, dataset="test/pendulum/inf-v0", **SMALL)


def test_episode_with_t_observations_is_refused(minari_root):
    episodes = pendulum_buffers([(3, True), (4, False)])
    episodes[1] = dataclasses.replace(episodes[1], observations=episodes[1].observations[:-1])  # T obs for T steps
    _create("test/pendulum/short-v0", episodes)
    with pytest.raises(DatasetError, match=r"Episode 1 .* 4 observations, 4 actions .*T\+1"):
        CQL("MlpPolicy", None, dataset="test/pendulum/short-v0", **SMALL)


def test_empty_dataset_is_refused(minari_root):
    _create("test/pendulum/empty-v0", [])
    with pytest.raises(DatasetError, match="empty"):
        CQL("MlpPolicy", None, dataset="test/pendulum/empty-v0", **SMALL)


def test_space_mismatch_says_which_and_how(handmade):
    with pytest.raises(DatasetError, match=r"observation space .* shapes differ.*Pendulum-v1"):
        CQL("MlpPolicy", "MountainCarContinuous-v0", dataset=handmade, **SMALL)


def test_discrete_actions_are_refused(minari_root):
    env = gym.make("CartPole-v1")
    episode = EpisodeBuffer_cartpole()
    minari.create_dataset_from_buffers(
        "test/cartpole/tiny-v0", [episode], env=env, author="t", author_email="t@t", code_permalink="t"
    )
    with pytest.raises(DatasetError, match=r"CQL takes Box actions.*Discrete\(2\).*`discrete` is True"):
        CQL("MlpPolicy", None, dataset="test/cartpole/tiny-v0", **SMALL)


def EpisodeBuffer_cartpole():  # noqa: N802 - a tiny factory
    from minari.data_collector import EpisodeBuffer

    return EpisodeBuffer(
        id=0,
        observations=np.zeros((3, 4), dtype=np.float32),
        actions=np.array([0, 1]),
        rewards=np.ones(2),
        terminations=np.array([False, True]),
        truncations=np.array([False, False]),
    )


def test_bad_hyperparameters_refused_before_loading(handmade, monkeypatch):
    import sb3_bcql.common.offline as offline

    monkeypatch.setattr(offline, "load_transitions", lambda *_: pytest.fail("loaded data before checking"))
    with pytest.raises(ValueError, match="cql_alpha"):
        CQL("MlpPolicy", None, dataset=handmade, cql_alpha=-1.0)
    with pytest.raises(ValueError, match="batch_size"):
        CQL("MlpPolicy", None, dataset=handmade, batch_size=0)


def test_normalisation_statistics_applied_and_saved(handmade, tmp_path):
    model = CQL("MlpPolicy", None, dataset=handmade, normalize_observations=True, **SMALL)
    raw = load_transitions(resolve_dataset(handmade)).observations
    mean, std = raw.mean(0), raw.std(0) + 1e-3
    np.testing.assert_allclose(model.policy.obs_normalizer.mean.numpy(), mean, rtol=1e-5)
    np.testing.assert_allclose(model.replay_buffer.observations.numpy(), (raw - mean) / std, rtol=1e-4, atol=1e-5)
    obs = raw[:5]
    with th.no_grad():
        by_hand = model.actor(th.as_tensor((obs - mean) / std), deterministic=True)
    np.testing.assert_allclose(
        model.predict(obs, deterministic=True)[0], model.policy.unscale_action(by_hand.numpy()), rtol=1e-5
    )
    model.save(tmp_path / "m")
    loaded = CQL.load(tmp_path / "m")
    np.testing.assert_allclose(loaded.policy.obs_normalizer.std.numpy(), std, rtol=1e-5)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def _write_d4rl(path, with_next):
    # 3 episodes: terminal at 2, timeout at 5, then 3 trailing steps without an end flag
    n = 9
    obs = np.stack([np.arange(n), np.zeros(n), np.zeros(n)], 1).astype(np.float32)
    with h5py.File(path, "w") as f:
        f["observations"] = obs
        f["actions"] = np.zeros((n, 1), dtype=np.float32)
        f["rewards"] = np.arange(n, dtype=np.float32)
        f["terminals"] = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool)
        f["timeouts"] = np.array([0, 0, 0, 0, 0, 1, 0, 0, 0], dtype=bool)
        if with_next:
            f["next_observations"] = obs + [100, 0, 0]


def test_d4rl_import_with_next_observations(tmp_path, minari_root):
    _write_d4rl(tmp_path / "d.hdf5", with_next=True)
    dataset = import_d4rl(tmp_path / "d.hdf5", "Pendulum-v1", "test/pendulum/d4rl-v2", ref_scores=PENDULUM_REF)
    data = load_transitions(dataset)
    assert data.n_steps == 9 and len(data.episode_starts) == 3
    np.testing.assert_array_equal(data.terminations, [0, 0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(data.truncations, [0, 0, 0, 0, 0, 1, 0, 0, 1])
    # within an episode the next observation is the next row; at each end the file's next_observation
    np.testing.assert_array_equal(data.next_observations[:, 0], [1, 2, 102, 4, 5, 105, 7, 8, 108])
    assert dataset.storage.metadata["ref_max_score"] == PENDULUM_REF[1]


def test_d4rl_import_without_next_observations_drops_unknown_finals(tmp_path, minari_root):
    _write_d4rl(tmp_path / "d0.hdf5", with_next=False)
    with h5py.File(tmp_path / "d0.hdf5") as f:
        episodes = d4rl_episodes({k: f[k][()] for k in f})
    assert [len(e.rewards) for e in episodes] == [3, 2, 2]
    np.testing.assert_array_equal(episodes[1].observations[:, 0], [3, 4, 5])
    assert episodes[1].truncations.tolist() == [False, True]
    assert episodes[0].terminations.tolist() == [False, False, True]


def test_d4rl_import_uses_d4rl_reference_scores(tmp_path, minari_root):
    with pytest.raises(ValueError, match="No D4RL reference scores"):
        _write_d4rl(tmp_path / "p.hdf5", with_next=True)
        import_d4rl(tmp_path / "p.hdf5", "Pendulum-v1", "test/pendulum/noref-v2")


def test_d4rl_import_refuses_a_file_that_is_not_hdf5(tmp_path, minari_root, capsys):
    from sb3_bcql.datasets.__main__ import main as datasets_main

    (tmp_path / "notes.hdf5").write_text("not an hdf5 file")
    with pytest.raises(SystemExit) as exit_info:  # one error line, no traceback
        datasets_main(["import-d4rl", str(tmp_path / "notes.hdf5"), "--env", "Hopper-v5", "--id", "test/hopper/x-v2"])
    assert exit_info.value.code == 2 and "is not an HDF5 file" in capsys.readouterr().err
    assert "test/hopper/x-v2" not in minari.list_local_datasets()
