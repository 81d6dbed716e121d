"""The SB3 API under offline learn(): callbacks, progress bar, loggers, save/load, continuation."""

from __future__ import annotations

import csv
import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import PENDULUM_REF
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnNoModelImprovement,
)
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bcql import CQL, DatasetError, NormalizedEvalCallback, evaluate_normalized
from sb3_bcql.datasets import build_datasets
from sb3_bcql.evaluation import NormalizedScoreInfo, OfflineEnv

SMALL = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, cql_n_actions=2, seed=0)


def params(model):
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


@pytest.mark.parametrize("env", [None, "Pendulum-v1", "gym", "vec"])
def test_env_forms(pendulum_random, env):
    if env == "gym":
        env = gym.make("Pendulum-v1")
    elif env == "vec":
        env = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    model = CQL("MlpPolicy", env, dataset=pendulum_random, **SMALL).learn(5)
    assert model.num_timesteps == 5 and model._n_updates == 5
    assert model.observation_space == gym.make("Pendulum-v1").observation_space


def test_one_timestep_is_one_gradient_step_and_callbacks_follow_it(pendulum_random, tmp_path):
    seen = []

    class Record(BaseCallback):
        def _on_step(self):
            seen.append((self.num_timesteps, self.model._n_updates))
            return True

    eval_env = Monitor(gym.make("Pendulum-v1"))
    evaluation = EvalCallback(eval_env, eval_freq=10, n_eval_episodes=1, log_path=str(tmp_path))
    checkpoints = CheckpointCallback(save_freq=15, save_path=str(tmp_path / "ckpt"))
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL)
    model.learn(30, callback=CallbackList([Record(), evaluation, checkpoints]), progress_bar=True)
    assert seen == [(t, t) for t in range(1, 31)]
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [10, 20, 30]
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["rl_model_15_steps.zip", "rl_model_30_steps.zip"]


def test_callback_stops_training(pendulum_random):
    class StopAt(BaseCallback):
        def _on_step(self):
            return self.num_timesteps < 7

    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL).learn(50, callback=StopAt())
    assert model.num_timesteps == 7


def test_stop_on_no_improvement(pendulum_random):
    stop = StopTrainingOnNoModelImprovement(max_no_improvement_evals=1, min_evals=1)
    evaluation = EvalCallback(
        Monitor(gym.make("Pendulum-v1")), eval_freq=5, n_eval_episodes=1, callback_after_eval=stop
    )
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL).learn(500, callback=evaluation)
    # it stops once an evaluation does not improve: after at least 3 evaluations, long before 500
    assert 15 <= model.num_timesteps < 500 and model.num_timesteps % 5 == 0


def test_loggers_record_averaged_metrics(pendulum_random, tmp_path):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL)
    model.set_logger(configure(str(tmp_path), ["stdout", "csv", "tensorboard"]))
    model.learn(20, log_interval=5)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["time/total_timesteps"]) for r in rows] == [5, 10, 15, 20]
    for key in ("train/critic_loss", "train/bellman_loss", "train/cql_loss", "train/actor_loss", "train/ent_coef"):
        assert all(np.isfinite(float(r[key])) for r in rows), key
    assert any(p.name.startswith("events.out.tfevents") for p in tmp_path.iterdir())


def test_tensorboard_log_argument(pendulum_random, tmp_path):
    CQL("MlpPolicy", None, dataset=pendulum_random, tensorboard_log=str(tmp_path), **SMALL).learn(3)
    assert (tmp_path / "CQL_1").is_dir()


def test_continuation_with_reset_false(pendulum_random):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL).learn(10)
    model.learn(5, reset_num_timesteps=False)
    assert model.num_timesteps == 15 and model._n_updates == 15
    model.learn(4)
    assert model.num_timesteps == 4


def test_save_load_predict_without_dataset(minari_root, tmp_path):
    dataset = build_datasets(
        "Pendulum-v1", ["random"], n_steps=300, namespace="throwaway", ref_scores=PENDULUM_REF, progress=False
    )["random"]
    model = CQL("MlpPolicy", None, dataset=dataset, **SMALL).learn(10)
    model.save(tmp_path / "model")
    shutil.rmtree(minari_root / "throwaway")  # the dataset is gone: loading and predicting must not need it
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        assert "MinariDataset" not in archive.read("data").decode()
    loaded = CQL.load(tmp_path / "model")
    assert loaded.dataset is None and loaded.dataset_id == "throwaway/pendulum/random-v0"
    assert loaded.replay_buffer is None
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert tuple(loaded.ref_scores) == PENDULUM_REF
    with pytest.raises(DatasetError, match="set_dataset"):
        loaded.learn(5)


def test_save_is_atomic(pendulum_random, tmp_path, monkeypatch):
    import stable_baselines3.common.base_class as base_class

    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL)
    model.save(tmp_path / "model.zip")
    before = (tmp_path / "model.zip").read_bytes()

    def broken_save(save_path, *args, **kwargs):
        save_path.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(base_class, "save_to_zip_file", broken_save)
    model.learn(3)
    with pytest.raises(KeyboardInterrupt):
        model.save(tmp_path / "model.zip")
    assert (tmp_path / "model.zip").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


def test_normalized_eval_callback_writes_scores(pendulum_random, tmp_path):
    callback = NormalizedEvalCallback(
        Monitor(gym.make("Pendulum-v1")), eval_freq=5, n_eval_episodes=2, log_path=str(tmp_path)
    )
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(10, callback=callback)
    data = np.load(tmp_path / "evaluations.npz")
    low, high = PENDULUM_REF
    np.testing.assert_allclose(data["normalized_results"], 100 * (data["results"] - low) / (high - low))
    with open(tmp_path / "progress.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval/normalized_score")]
    assert len(rows) == 2


def test_evaluate_normalized_uses_dataset_env_and_scores(pendulum_random):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **SMALL)
    result = evaluate_normalized(model, n_eval_episodes=2, seed=0)
    low, high = PENDULUM_REF
    np.testing.assert_allclose(result.normalized, 100 * (result.returns - low) / (high - low))
    assert result.lengths.tolist() == [200, 200]
    assert "normalized score" in str(result)


def test_offline_env_d4rl_api(handmade):
    env = OfflineEnv("test/pendulum/handmade-v0")
    data = env.get_dataset()
    assert set(data) == {"observations", "actions", "rewards", "next_observations", "terminals", "timeouts"}
    assert data["observations"].shape == (12, 3) and data["terminals"].sum() == 2 and data["timeouts"].sum() == 1
    np.testing.assert_allclose(env.get_normalized_score(-150.0), 100.0)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_normalized_score_info_wrapper():
    env = NormalizedScoreInfo(gym.make("Pendulum-v1"), PENDULUM_REF)
    env.reset(seed=0)
    total, info, done = 0.0, {}, False
    while not done:
        _, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        total += reward
        done = terminated or truncated
        if not done:
            assert "normalized_score" not in info
    assert info["normalized_score"] == pytest.approx(
        100 * (total - PENDULUM_REF[0]) / (PENDULUM_REF[1] - PENDULUM_REF[0])
    )
