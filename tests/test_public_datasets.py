"""The public Minari MuJoCo datasets' shape: ids ``mujoco/<robot>/<level>-v0``, no reference scores.

The datasets are made here with Minari's own API (no network): the id, the env (Hopper-v5) and the metadata
shape of the public ones, without ``ref_min_score`` / ``ref_max_score``.
"""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer

from sb3_bcql import BCQL, CQL, evaluate_dataset, evaluate_normalized
from sb3_bcql.common.reference_scores import D4RL_REF_SCORES, DATASET_SOURCE, reference_scores_and_source
from sb3_bcql.datasets import combine_datasets

TINY = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, cql_n_actions=2, seed=0)


def public_shaped(dataset_id: str, seed: int, n_episodes: int = 4, **metadata) -> minari.MinariDataset:
    """Random-action Hopper-v5 episodes under ``dataset_id``, as Minari's own API writes them."""
    env = gym.make("Hopper-v5")
    rng = np.random.default_rng(seed)
    episodes = []
    for index in range(n_episodes):
        obs, _ = env.reset(seed=seed * 100 + index)
        observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
        for step in range(40):
            action = rng.uniform(-1, 1, size=3).astype(np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or step == 39
            observations.append(obs), actions.append(action), rewards.append(reward)
            terminations.append(terminated), truncations.append(truncated and not terminated)
            if terminated or truncated:
                break
        episodes.append(
            EpisodeBuffer(
                id=index,
                observations=np.asarray(observations),
                actions=np.asarray(actions),
                rewards=np.asarray(rewards),
                terminations=np.asarray(terminations),
                truncations=np.asarray(truncations),
            )
        )
    return minari.create_dataset_from_buffers(
        dataset_id, episodes, env=env, algorithm_name="SB3/SAC", author="tests", author_email="tests@localhost",
        code_permalink="tests", **metadata,
    )  # fmt: skip


@pytest.fixture(scope="module")
def hopper_medium(minari_root):
    return public_shaped("mujoco/hopper/medium-v0", seed=1)


@pytest.fixture(scope="module")
def hopper_expert(minari_root):
    return public_shaped("mujoco/hopper/expert-v0", seed=2)


def test_public_ids_of_d4rl_robots_take_d4rl_references(hopper_medium):
    assert "ref_min_score" not in hopper_medium.storage.metadata  # the public datasets' shape
    ref, source = reference_scores_and_source(hopper_medium)
    assert ref == D4RL_REF_SCORES["hopper"] and "D4RL" in source and "hopper" in source


def test_a_datasets_own_references_win(minari_root):
    own = public_shaped("mujoco/hopper/simple-v0", seed=3, ref_min_score=-5.0, ref_max_score=50.0)
    assert reference_scores_and_source(own) == ((-5.0, 50.0), DATASET_SOURCE)
    other = public_shaped("mujoco-like/hopper/medium-v0", seed=4)  # not a public MuJoCo id: no references
    assert reference_scores_and_source(other) == (None, None)


def test_the_readme_example_scores_on_a_public_shaped_dataset(hopper_medium, tmp_path):
    model = BCQL(
        "MlpPolicy", "Hopper-v5", dataset="mujoco/hopper/medium-v0", reference_policy="bc", reference_steps=5,
        generator_steps=5, generator_kwargs=dict(net_arch=[16]), **TINY,
    ).learn(10)  # fmt: skip
    result = evaluate_normalized(model, n_eval_episodes=2, seed=0)
    assert result.normalized is not None and np.isfinite(result.normalized).all()
    assert result.ref_scores == D4RL_REF_SCORES["hopper"] and "D4RL" in result.ref_source
    assert "D4RL" in str(result)  # the printed result says which references it used
    model.save(tmp_path / "bcql")
    loaded = BCQL.load(tmp_path / "bcql")  # the references and their source are saved with the model
    assert loaded.ref_scores == D4RL_REF_SCORES["hopper"] and loaded.ref_scores_source == model.ref_scores_source
    given = evaluate_normalized(model, n_eval_episodes=1, seed=0, ref_scores=(0.0, 100.0))
    assert given.ref_scores == (0.0, 100.0) and given.ref_source == "given as ref_scores="
    assert given.normalized[0] == pytest.approx(given.returns[0])


def test_the_behaviour_policys_score_is_the_datasets_returns(hopper_medium):
    result = evaluate_dataset(hopper_medium)
    returns = [float(np.sum(episode.rewards)) for episode in hopper_medium.iterate_episodes()]
    np.testing.assert_allclose(result.returns, returns, rtol=1e-6)
    low, high = D4RL_REF_SCORES["hopper"]
    np.testing.assert_allclose(result.normalized, 100 * (np.asarray(returns) - low) / (high - low), rtol=1e-6)


def test_combine_makes_medium_expert_from_the_public_levels(hopper_medium, hopper_expert, minari_root):
    combined = combine_datasets(["mujoco/hopper/medium-v0", "mujoco/hopper/expert-v0"], "local/hopper/medium-expert-v0")
    assert combined.total_episodes == hopper_medium.total_episodes + hopper_expert.total_episodes
    assert combined.total_steps == hopper_medium.total_steps + hopper_expert.total_steps
    # the sources' (D4RL) references travel with it, as the dataset's own
    assert reference_scores_and_source(combined) == (D4RL_REF_SCORES["hopper"], DATASET_SOURCE)
    CQL("MlpPolicy", "Hopper-v5", dataset="local/hopper/medium-expert-v0", **TINY).learn(2)
    with pytest.raises(FileExistsError, match="already exists"):
        combine_datasets(["mujoco/hopper/medium-v0", "mujoco/hopper/expert-v0"], "local/hopper/medium-expert-v0")


def test_combine_from_the_command_line(hopper_medium, hopper_expert, minari_root):
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.datasets", "combine", "mujoco/hopper/medium-v0", "mujoco/hopper/expert-v0",
         "--id", "cli/hopper/medium-expert-v0"],
        capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"}, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert f"{hopper_medium.total_episodes + hopper_expert.total_episodes} episodes" in result.stdout
    assert "cli/hopper/medium-expert-v0" in minari.list_local_datasets()


def test_the_zoos_default_hopper_entry_scores_on_a_public_shaped_dataset(hopper_medium, tmp_path):
    # the default Hopper-v5 entry names mujoco/hopper/medium-v0; 4 gradient steps, an evaluation every 2
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.train", "--algo", "cql", "--env", "Hopper-v5", "-n", "4", "--eval-freq", "2",
         "--eval-episodes", "1", "--num-threads", "1", "--verbose", "0", "-f", str(tmp_path / "logs")],
        capture_output=True, text=True, cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    (npz,) = (tmp_path / "logs" / "cql").glob("Hopper-v5_*/evaluations.npz")
    evaluations = np.load(npz)
    assert evaluations["normalized_results"].shape == (2, 1) and np.isfinite(evaluations["normalized_results"]).all()
    assert tuple(evaluations["ref_scores"]) == D4RL_REF_SCORES["hopper"] and "D4RL" in str(evaluations["ref_source"])
    low, high = D4RL_REF_SCORES["hopper"]
    assert evaluations["normalized_results"][0, 0] == pytest.approx(
        100 * (evaluations["results"][0, 0] - low) / (high - low)
    )
