"""The D4RL-style dataset builder, its command line, and the README's main job."""

from __future__ import annotations

import os
import subprocess
import sys

import minari
import numpy as np
import pytest
from conftest import PENDULUM_REF
from stable_baselines3 import SAC

from sb3_bcql.common.data import load_transitions
from sb3_bcql.datasets import build_datasets, default_dataset_id, env_short_name
from sb3_bcql.datasets.builder import BEHAVIOR_CACHE, load_behavior


def test_names():
    assert env_short_name("Hopper-v5") == "hopper"
    assert env_short_name("ns/InvertedPendulum-v5") == "invertedpendulum"
    assert default_dataset_id("HalfCheetah-v5", "medium-replay") == "local/halfcheetah/medium-replay-v0"


def test_random_level_records_env_and_scores(pendulum_random):
    assert pendulum_random.total_steps == 2000 and pendulum_random.total_episodes == 10
    meta = pendulum_random.storage.metadata
    assert (meta["ref_min_score"], meta["ref_max_score"]) == PENDULUM_REF
    assert pendulum_random.recover_environment(eval_env=True).spec.id == "Pendulum-v1"
    data = load_transitions(pendulum_random)
    assert data.truncations.sum() == 10 and data.terminations.sum() == 0


def test_sac_levels(minari_root):
    built = build_datasets(
        "Pendulum-v1",
        ["medium", "medium-replay", "expert", "medium-expert"],
        n_steps=400,
        sac_timesteps=600,
        namespace="sac",
        eval_episodes=1,
        sac_kwargs=dict(policy_kwargs=dict(net_arch=[32, 32])),
        ref_scores=PENDULUM_REF,  # a 600-step SAC "expert" is no better than random: its returns would be refused
        progress=False,
    )
    medium, replay, expert, mixed = (built[k] for k in ("medium", "medium-replay", "expert", "medium-expert"))
    assert medium.total_steps == expert.total_steps == 400
    assert mixed.total_steps == 800 and mixed.total_episodes == medium.total_episodes + expert.total_episodes
    description = medium.storage.metadata["description"]
    checkpoint = int(description.split("medium checkpoint at step ")[1].split()[0])
    assert replay.total_steps == checkpoint  # everything SAC collected up to the medium checkpoint
    data = load_transitions(replay)
    # within each replay episode, each next observation is the following step's observation
    for start, end in zip(data.episode_starts, [*data.episode_starts[1:], data.n_steps]):
        np.testing.assert_array_equal(data.next_observations[start : end - 1], data.step_observations[start + 1 : end])
    assert np.all(np.abs(data.actions) <= 2.0)  # unscaled back to Pendulum's [-2, 2]
    low, high = medium.storage.metadata["ref_min_score"], medium.storage.metadata["ref_max_score"]
    assert (low, high) == PENDULUM_REF


def test_a_later_build_reuses_the_behaviour_learner(minari_root, monkeypatch):
    recipe = dict(
        n_steps=200, sac_timesteps=500, eval_episodes=1, sac_kwargs=dict(policy_kwargs=dict(net_arch=[16, 16])),
        progress=False,
    )  # fmt: skip
    first = build_datasets("Pendulum-v1", ["medium"], namespace="reuse", **recipe)["medium"]
    kept = [p.name for p in (minari_root / BEHAVIOR_CACHE).iterdir() if p.name.startswith("Pendulum-v1-sac500-")]
    assert len(kept) == 1 and not kept[0].endswith(".partial")
    assert not any(BEHAVIOR_CACHE in dataset_id for dataset_id in minari.list_local_datasets())  # Minari skips it

    def no_training(*args, **kwargs):
        raise AssertionError("SAC trained again")

    monkeypatch.setattr(SAC, "learn", no_training)
    later = build_datasets("Pendulum-v1", ["medium-replay", "expert"], namespace="reuse", **recipe)
    for dataset in later.values():  # the same behaviour learner: the same returns and checkpoint
        assert dataset.storage.metadata["ref_min_score"] == first.storage.metadata["ref_min_score"]
        assert dataset.storage.metadata["ref_max_score"] == first.storage.metadata["ref_max_score"]
    description = first.storage.metadata["description"]
    checkpoint = int(description.split("medium checkpoint at step ")[1].split()[0])
    assert later["medium-replay"].total_steps == checkpoint and later["expert"].total_steps == 200
    assert later["expert"].storage.metadata["description"].endswith(description.split("built by sb3_bcql.")[1])
    with pytest.raises(AssertionError, match="SAC trained again"):  # another recipe: another learner
        build_datasets("Pendulum-v1", ["medium"], namespace="reuse-other", **{**recipe, "sac_timesteps": 400})
    with pytest.raises(AssertionError, match="SAC trained again"):
        build_datasets("Pendulum-v1", ["medium"], namespace="reuse-fresh", reuse_behavior=False, **recipe)
    monkeypatch.undo()
    (minari_root / BEHAVIOR_CACHE / kept[0] / "expert.zip").write_bytes(b"damaged")
    with pytest.warns(UserWarning, match="could not be loaded"):  # a damaged save is trained again, then replaced
        build_datasets("Pendulum-v1", ["medium"], namespace="reuse-damaged", **recipe)
    assert load_behavior(minari_root / BEHAVIOR_CACHE / kept[0]) is not None


def test_builds_are_reproducible(minari_root):
    def build(namespace):
        dataset = build_datasets("InvertedPendulum-v5", ["random"], n_steps=300, namespace=namespace, progress=False)
        return dataset["random"]

    first, second = build("repro-a"), build("repro-b")
    np.testing.assert_array_equal(load_transitions(first).actions, load_transitions(second).actions)
    assert first.storage.metadata["ref_min_score"] == second.storage.metadata["ref_min_score"]


def test_existing_dataset_is_not_overwritten(pendulum_random):
    before = pendulum_random.total_steps
    with pytest.raises(FileExistsError, match="overwrite"):
        build_datasets("Pendulum-v1", ["random"], n_steps=50, ref_scores=PENDULUM_REF, progress=False)
    assert minari.load_dataset("local/pendulum/random-v0").total_steps == before


def test_unknown_level_is_refused_before_work(minari_root):
    with pytest.raises(ValueError, match="Unknown dataset level"):
        build_datasets("Pendulum-v1", ["medium-ish"])


def run_module(*args):
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, env=env, timeout=300)


def test_build_command_line(minari_root):
    result = run_module(
        "sb3_bcql.datasets", "build", "--env", "InvertedPendulum-v5", "--levels", "random", "--steps", "300",
        "--namespace", "cli", "--quiet",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "built cli/invertedpendulum/random-v0: " in result.stdout and "300 steps" in result.stdout
    meta = minari.load_dataset("cli/invertedpendulum/random-v0").storage.metadata
    assert meta["ref_max_score"] == 1000.0 and 0 < meta["ref_min_score"] < 50
    listing = run_module("sb3_bcql.datasets", "list")
    assert "cli/invertedpendulum/random-v0" in listing.stdout


def test_main_job_end_to_end(tmp_path):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "MINARI_DATASETS_PATH": str(tmp_path / "data")}
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.quickstart", "--steps", "100", "--data-steps", "500", "--sac-steps", "300",
         "--eval-episodes", "2", "--generator-steps", "20", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "building local/invertedpendulum/medium-v0" in result.stdout  # the default: medium data
    assert "CQL: normalized score" in result.stdout and "BCQL: normalized score" in result.stdout
    assert "BCQL boundary states: KL" in result.stdout
    # the closing table: the behaviour policy's score from the data's episodes, then CQL's and BCQL's
    table = result.stdout[result.stdout.index("| policy | normalised score |") :]
    rows = [line.split(" | ")[0].strip("| ") for line in table.splitlines()[2:5]]
    assert rows == ["behaviour policy (the data)", "CQL", "BCQL"]
    assert "Normalised: 0 = return" in table
    assert (tmp_path / "run" / "cql.zip").is_file() and (tmp_path / "run" / "bcql.zip").is_file()
