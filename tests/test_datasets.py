"""The D4RL-style dataset builder, its command line, and the README's main job."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import gymnasium as gym
import minari
import numpy as np
import pytest
from conftest import PENDULUM_REF
from stable_baselines3 import SAC

from sb3_bcql.common.data import load_transitions
from sb3_bcql.datasets import build_datasets, default_dataset_id, env_short_name
from sb3_bcql.datasets.builder import BEHAVIOR_CACHE, load_behavior, noisy_policy, train_behavior
from sb3_bcql.evaluation.scores import evaluate_dataset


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

    # every level of a recipe is normalised by the same expert: the final SAC, not the medium checkpoint
    returns = json.loads((minari_root / BEHAVIOR_CACHE / kept[0] / "returns.json").read_text())
    meta = first.storage.metadata
    assert (meta["ref_min_score"], meta["ref_max_score"]) == (returns["random_return"], returns["expert_return"])
    assert meta["ref_max_score"] != returns["medium_return"]
    assert "the SB3 SAC expert after 500 steps" in meta["ref_source"]
    monkeypatch.setattr(SAC, "learn", no_training)
    later = build_datasets("Pendulum-v1", ["medium-replay", "full-replay", "expert"], namespace="reuse", **recipe)
    for dataset in later.values():  # the same behaviour learner: the same returns and checkpoint
        assert dataset.storage.metadata["ref_min_score"] == first.storage.metadata["ref_min_score"]
        assert dataset.storage.metadata["ref_max_score"] == first.storage.metadata["ref_max_score"]
    description = first.storage.metadata["description"]
    checkpoint = int(description.split("medium checkpoint at step ")[1].split()[0])
    assert later["medium-replay"].total_steps == checkpoint and later["expert"].total_steps == 200
    full = load_transitions(later["full-replay"])
    assert full.n_steps == 500  # all SAC collected; medium-replay is its beginning
    np.testing.assert_array_equal(full.actions[:checkpoint], load_transitions(later["medium-replay"]).actions)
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


def test_noisy_expert_level_and_the_known_maximum_as_reference(minari_root):
    recipe = dict(sac_timesteps=400, eval_episodes=1, sac_kwargs=dict(policy_kwargs=dict(net_arch=[16, 16])))
    with pytest.warns(UserWarning, match="short of the env's maximum 1000"):  # a 400-step SAC balances briefly
        built = build_datasets(
            "InvertedPendulum-v5", ["medium", "noisy-expert"], n_steps=300, namespace="noisy", progress=False, **recipe
        )
    (kept,) = (minari_root / BEHAVIOR_CACHE).glob("InvertedPendulum-v5-sac400-*")
    returns = json.loads((kept / "returns.json").read_text())
    for dataset in built.values():  # both levels: random actions at 0, the env's maximum at 100
        meta = dataset.storage.metadata
        assert (meta["ref_min_score"], meta["ref_max_score"]) == (returns["random_return"], 1000.0)
        assert meta["ref_max_score"] >= returns["expert_return"]  # never the return of a learner stopped early
        assert "InvertedPendulum's maximum return" in meta["ref_source"]
        assert "InvertedPendulum's maximum return" in evaluate_dataset(dataset).ref_source
    noisy = built["noisy-expert"]
    assert (
        noisy.total_steps == 300 and "probability 0.3, a uniform random action" in noisy.storage.metadata["description"]
    )
    assert np.all(np.abs(load_transitions(noisy).actions) <= 3.0)  # unscaled to InvertedPendulum's [-3, 3]


def test_noisy_policy_is_the_expert_plus_its_noise(minari_root):
    env = gym.make("InvertedPendulum-v5")
    agent = SAC("MlpPolicy", env, seed=0, policy_kwargs=dict(net_arch=[8]))
    obs = np.stack([env.observation_space.sample() for _ in range(400)])
    expert = agent.predict(obs, deterministic=True)[0]
    clean = noisy_policy(agent, env.action_space, noise_std=0.0, random_prob=0.0, seed=0)
    np.testing.assert_allclose(np.stack([clean(o) for o in obs]), expert, atol=1e-5)
    gaussian = noisy_policy(agent, env.action_space, 0.3, 0.0, seed=0)
    noisy = np.stack([gaussian(o) for o in obs])
    assert np.all(np.abs(noisy) <= 3.0) and 0.5 < np.std(noisy - expert) < 1.0  # std 0.3 of [-1, 1] is 0.9 here
    random = noisy_policy(agent, env.action_space, 0.0, 1.0, seed=0)
    uniform = np.stack([random(o) for o in obs])
    assert np.all(np.abs(uniform) <= 3.0) and abs(np.mean(np.abs(uniform)) - 1.5) < 0.2  # uniform on [-3, 3]


def test_behaviour_learner_stops_at_the_known_maximum():
    behavior = train_behavior(
        "InvertedPendulum-v5", 2000, eval_freq=200, eval_episodes=1, max_return=1.0, progress=False,
        sac_kwargs=dict(policy_kwargs=dict(net_arch=[8])),
    )  # fmt: skip
    # every episode returns at least 1, so the first evaluation ends the training
    assert behavior.expert.num_timesteps == 200 and [step for step, _ in behavior.log] == [200]


def test_the_medium_checkpoint_can_be_chosen_by_its_score(minari_root):
    from sb3_bcql.datasets.builder import _medium_target

    behavior = {
        target: train_behavior(
            "InvertedPendulum-v5",
            800,
            eval_freq=200,
            eval_episodes=1,
            progress=False,
            medium_return=target,
            sac_kwargs=dict(policy_kwargs=dict(net_arch=[8])),
        )  # fmt: skip
        for target in (0.0, 1e4)
    }
    returns = [ret for _, ret in behavior[0.0].log]
    assert len(returns) == 4 and behavior[0.0].log == behavior[1e4].log  # the same training ...
    assert behavior[0.0].medium_return == min(returns) and behavior[1e4].medium_return == max(returns)  # ... chosen
    # a normalised score on D4RL's hopper references (-20.3, 3234.3), or on given ones
    assert _medium_target("Hopper-v5", 40.0, None) == pytest.approx(-20.272305 + 0.4 * (3234.3 + 20.272305))
    assert _medium_target("Pendulum-v1", 50.0, PENDULUM_REF) == pytest.approx(sum(PENDULUM_REF) / 2)
    assert _medium_target("Hopper-v5", None, None) is None
    with pytest.raises(ValueError, match="reference returns are not known before"):
        build_datasets("Pendulum-v1", ["medium"], sac_timesteps=100, medium_score=40.0, progress=False)
    assert "local/pendulum/medium-v0" not in minari.list_local_datasets()  # refused before any training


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
        [sys.executable, "-m", "sb3_bcql.quickstart", "--steps", "100", "--sac-steps", "300", "--eval-episodes", "2",
         "--generator-steps", "20", "--ref-min", "-1200", "--ref-max", "-150", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "building local/pendulum/full-replay-v0" in result.stdout  # the default: the SAC learner's replay
    learners = ["BC", "CQL", "IQL", "TD3+BC", "BCQL"]
    for name in learners:
        assert f"{name}: normalized score" in result.stdout
    assert "BCQL boundary states: KL" in result.stdout
    assert "boundary generator" in result.stderr  # the generator's fit shows its progress
    # the closing table: the behaviour policy's score from the data's episodes, then each learner's with its time
    table = result.stdout[result.stdout.index("| policy | normalised score |") :]
    rows = [line.split(" | ") for line in table.splitlines()[2:8]]
    assert [row[0].strip("| ") for row in rows] == ["behaviour policy (the data)", *learners]
    assert all(row[-1].strip(" |").endswith(" s") for row in rows[1:])  # every learner's training time
    assert "Normalised: 0 = return -1200.0, 100 = return -150.0" in table
    for name in ("cql", "iql", "td3bc", "bcql"):
        assert (tmp_path / "run" / f"{name}.zip").is_file()
    summary = json.loads((tmp_path / "run" / "results.json").read_text())
    assert list(summary["policies"]) == ["behaviour policy (the data)", *learners]
    assert summary["policies"]["CQL"]["train_seconds"] > 0
    # the data is everything the SAC learner collected (whole rounds of its train_freq: 304 steps for 300)
    (kept,) = (tmp_path / "data" / BEHAVIOR_CACHE).glob("Pendulum-v1-sac300-*")
    collected = SAC.load(kept / "expert.zip", device="cpu").num_timesteps
    data = minari.MinariDataset(tmp_path / "data" / "local" / "pendulum" / "full-replay-v0" / "data")
    assert data.total_steps == collected >= 300


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--env", "NotAnEnv-v0"], "NotAnEnv"),
        (["--data-steps", "0"], "--data-steps"),
        (["--level", "nonsense"], "not a dataset level"),
        (["--steps", "-1"], "--steps"),
        (["--boundary-weight", "-1"], "--boundary-weight"),
        (["--ref-min", "0"], "both --ref-min and --ref-max"),
        (["--ref-min", "5", "--ref-max", "1"], "ref-min"),
    ],
)
def test_main_job_refuses_bad_options_before_any_work(arguments, message, tmp_path, capsys, monkeypatch):
    from sb3_bcql.quickstart import parse_args

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        parse_args(arguments)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and message in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())  # nothing made


def test_a_coverage_hole_removes_the_states_above_the_cut_and_splits_episodes(handmade):
    """The handmade episodes' observation coordinate 1 is the step: cutting it above its 50th percentile keeps each
    episode's first steps, truncated before the first removed one, with the true next observation kept."""
    from sb3_bcql.common.data import DatasetError
    from sb3_bcql.datasets import coverage_threshold, cut_coverage_hole

    threshold = coverage_threshold(handmade, 1, 50.0)  # steps 0-3, 0-2, 0-4: the median step is 1.5
    assert threshold == 1.5
    hole = cut_coverage_hole(handmade, "test/pendulum/handmade-hole-v0", 1, 50.0)
    episodes = list(hole.iterate_episodes())
    assert [len(e.actions) for e in episodes] == [2, 2, 2]
    for episode in episodes:
        assert episode.observations[:-1, 1].max() <= threshold
        assert episode.observations[-1, 1] == 2.0  # the next observation of the last kept step, in the hole
        assert episode.truncations[-1] and not episode.terminations.any()
    assert (
        hole.storage.metadata["ref_min_score"] == PENDULUM_REF[0]
        and "coordinate 1" in hole.storage.metadata["description"]
    )
    kept = cut_coverage_hole(handmade, "test/pendulum/handmade-all-v0", 1, 100.0)  # nothing cut: as the source
    assert [bool(e.terminations[-1]) for e in kept.iterate_episodes()] == [True, False, True]
    below = cut_coverage_hole(handmade, "test/pendulum/handmade-low-v0", 1, 50.0, side="below")  # steps >= 1.5
    assert [len(e.actions) for e in below.iterate_episodes()] == [2, 1, 3]
    assert [e.observations[0, 1] for e in below.iterate_episodes()] == [2.0, 2.0, 2.0]
    with pytest.raises(DatasetError, match="no coordinate 7"):
        cut_coverage_hole(handmade, "test/pendulum/handmade-bad-v0", 7, 50.0)
