"""The contract every registered algorithm keeps (as SB3's tests run over its ``MODEL_LIST``): it learns, saves and
loads, resumes from a checkpoint as the straight run, refuses bad settings before any work, runs from the zoo,
is evaluated by FQE and attacked, fine-tunes where its entry says so, and learns a tiny task. These are the
algorithms for Box actions; ``test_discrete.py`` holds the Discrete ones' contract."""

from __future__ import annotations

import inspect
import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.logger import configure

from sb3_bcql import FQE, DatasetError, evaluate_normalized
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.evaluation.attacks import AdversarialObservation
from sb3_bcql.registry import ALGORITHMS

#: the algorithms for Box actions (the discrete ones keep the same contract in test_discrete.py)
CONTINUOUS = [entry for entry in ALGORITHMS if not entry.discrete]
ENTRIES = pytest.mark.parametrize("entry", CONTINUOUS, ids=[entry.name for entry in CONTINUOUS])
#: small networks and batches for every algorithm
SMALL = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, seed=0)
#: what makes an algorithm's own defaults small (none for those whose defaults are cheap)
CHEAP = {
    "CQL": dict(cql_n_actions=2),
    "CalQL": dict(cql_n_actions=2),
    "BCQL": dict(
        cql_n_actions=2, reference_policy="bc", reference_steps=20, generator_steps=10, generator_batch_size=8
    ),  # fmt: skip
    "BIQL": dict(reference_policy="bc", reference_steps=20, generator_steps=10, generator_batch_size=8),
}


def small(entry, **more):
    return {**SMALL, **CHEAP.get(entry.name, {}), **more}


def flat(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()])


@ENTRIES
def test_learns_logs_and_predicts_in_the_action_space(entry, pendulum_random, tmp_path):
    model = entry.load()("MlpPolicy", None, dataset=pendulum_random, **small(entry))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    before = flat(model.policy).clone()
    model.learn(20, log_interval=10)
    assert model.num_timesteps == 20 and model._n_updates >= 10
    assert not th.equal(before, flat(model.policy))
    logged = (tmp_path / "progress.csv").read_text().splitlines()
    header = logged[0].split(",")
    losses = [name for name in header if name.startswith("train/") and name.endswith("_loss")]
    assert losses, header
    for row in logged[1:]:
        values = dict(zip(header, row.split(",")))
        assert all(math.isfinite(float(values[name])) for name in losses if values[name])
    obs = np.random.default_rng(0).normal(size=(9, 3)).astype(np.float32) * 3
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert actions.shape == (9, 1) and np.all(np.abs(actions) <= 2.0)  # Pendulum's bounds


@ENTRIES
def test_actor_is_of_its_registered_kind(entry, pendulum_random):
    model = entry.load()("MlpPolicy", None, dataset=pendulum_random, **small(entry))
    obs = np.random.default_rng(1).normal(size=(64, 3)).astype(np.float32)
    first, second = (model.predict(obs, deterministic=False)[0] for _ in range(2))
    if entry.actor == "deterministic":
        np.testing.assert_array_equal(first, second)
    else:
        assert not np.array_equal(first, second)
    squashed = isinstance(getattr(model.policy.actor, "action_dist", None), SquashedDiagGaussianDistribution)
    assert squashed == (entry.actor == "squashed_gaussian")


@ENTRIES
def test_save_load_keeps_predictions_and_the_normalisation(entry, pendulum_random, tmp_path):
    cls = entry.load()
    model = cls("MlpPolicy", None, dataset=pendulum_random, **small(entry)).learn(10)
    model.save(tmp_path / "model")
    loaded = cls.load(tmp_path / "model")
    assert loaded.replay_buffer is None and loaded.dataset_id == pendulum_random.id
    raw = np.random.default_rng(2).normal(size=(7, 3)).astype(np.float32) * 4
    np.testing.assert_array_equal(loaded.predict(raw, deterministic=True)[0], model.predict(raw, deterministic=True)[0])
    # the dataset's statistics are saved and applied to raw observations at predict time
    observations = model.replay_buffer.observations  # stored normalised
    assert abs(float(observations.mean())) < 0.05 and abs(float(observations.std()) - 1) < 0.05
    normalizer = loaded.obs_normalizer
    assert not th.allclose(normalizer.mean, th.zeros(3)) and th.equal(normalizer.std, model.obs_normalizer.std)
    with th.no_grad():
        by_hand = loaded.policy._predict(normalizer(th.as_tensor(raw)), deterministic=True).numpy()
    np.testing.assert_allclose(loaded.predict(raw, deterministic=True)[0], loaded.policy.unscale_action(by_hand))


@ENTRIES
def test_a_run_resumed_from_a_checkpoint_is_the_straight_run(entry, pendulum_random, tmp_path):
    cls = entry.load()
    straight = cls("MlpPolicy", None, dataset=pendulum_random, **small(entry))
    straight.learn(30, callback=CheckpointCallback(15, str(tmp_path), name_prefix="ckpt"))
    resumed = cls.load(tmp_path / "ckpt_15_steps", dataset=pendulum_random)
    resumed.learn(15, reset_num_timesteps=False)
    assert resumed.num_timesteps == 30 == straight.num_timesteps
    assert th.equal(flat(resumed.policy), flat(straight.policy))


@ENTRIES
def test_bad_settings_are_refused_before_the_dataset_is_opened(entry):
    cls = entry.load()
    names: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if isinstance(klass, type) and issubclass(klass, OfflineAlgorithm):
            names.update({**inspect.signature(klass.__init__).parameters, **names})
    numeric = [name for name, p in names.items() if isinstance(p.default, float) and not isinstance(p.default, bool)]
    assert len(numeric) >= 4, numeric
    for name in numeric:  # a missing dataset would raise DatasetError: each value is refused first
        with pytest.raises(ValueError, match=name) as error:
            cls("MlpPolicy", None, dataset="missing/nothing/here-v0", **{name: float("nan")})
        assert not isinstance(error.value, DatasetError), name
    with pytest.raises(TypeError):
        cls.check_settings("MlpPolicy", not_a_setting=1)
    cls.check_settings("MlpPolicy", **small(entry))


@ENTRIES
def test_fqe_evaluates_a_saved_model(entry, pendulum_random, tmp_path):
    model = entry.load()("MlpPolicy", None, dataset=pendulum_random, **small(entry)).learn(10)
    model.save(tmp_path / "model")
    fqe = FQE(tmp_path / "model.zip", pendulum_random, policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, seed=0)
    assert type(fqe.policy.evaluated) is type(model.policy)
    estimate = fqe.learn(20).estimate(n_bootstrap=20)
    assert math.isfinite(estimate.initial_value)


@ENTRIES
def test_attacks_reach_its_actor_and_critic(entry, pendulum_random):
    model = entry.load()("MlpPolicy", None, dataset=pendulum_random, **small(entry))
    env = AdversarialObservation(gym.make("Pendulum-v1"), model, epsilon=0.3, attack="min_q", steps=2, seed=0)
    obs, _ = env.reset(seed=0)
    clean = env.unwrapped._get_obs()
    assert obs.shape == (3,) and not np.allclose(obs, clean) and np.all(np.abs(obs - clean) <= 0.3 + 1e-6)


@ENTRIES
def test_finetunes_exactly_where_its_entry_says(entry, pendulum_random):
    cls = entry.load()
    assert hasattr(cls, "finetune") == entry.finetunes
    if entry.finetunes:
        model = cls("MlpPolicy", None, dataset=pendulum_random, **small(entry)).learn(5)
        model.finetune("Pendulum-v1", 20, seed=0)
        assert model.phase == "offline" and model.online_buffer.size() == 20


@ENTRIES
def test_the_zoo_trains_it_from_its_hyperparameter_file(entry, pendulum_random, tmp_path):
    settings = {**CHEAP.get(entry.name, {}), "batch_size": 16}
    params = [f"{name}:{value!r}" for name, value in settings.items()]
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.train", "--algo", entry.zoo_name, "--env", "Pendulum-v1"]
        + ["--dataset", "random", "-n", "20", "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]
        + ["-params", "policy_kwargs:dict(net_arch=[16, 16])", *params],
        cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    model = entry.load().load(tmp_path / "logs" / entry.zoo_name / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.num_timesteps == 20 and model.batch_size == 16


#: the settings on the tiny task (the rest the algorithm's defaults), and the steps: these, where an algorithm has
#: none of its own below
LEARNING_DEFAULT = (dict(learning_rate=1e-3, batch_size=128), 1500)
LEARNING = {
    "CQL": (dict(learning_rate=1e-3, actor_learning_rate=1e-3, batch_size=128, cql_n_actions=4), 1500),
    "CalQL": (dict(learning_rate=1e-3, actor_learning_rate=1e-3, batch_size=128, cql_n_actions=4), 1500),
    "BCQL": (
        dict(learning_rate=1e-3, actor_learning_rate=1e-3, batch_size=128, cql_n_actions=4, reference_policy="bc")
        | dict(reference_steps=500, generator_steps=100),
        1500,
    ),
    "BIQL": (
        dict(learning_rate=1e-3, batch_size=128, reference_policy="bc", reference_steps=500, generator_steps=100),
        1500,
    ),
}


@ENTRIES
def test_learns_the_tiny_task(entry, inverted_pendulum_random):
    """On random InvertedPendulum data (the random policy returns 5.0 an episode) each algorithm's policy balances
    several times longer. The bar is 3x the random policy's return; each algorithm's returns with these settings,
    seeds 0-2, are in benchmarks/README.md ("The learning tests' margins")."""
    settings, steps = LEARNING.get(entry.name, LEARNING_DEFAULT)
    model = entry.load()(
        "MlpPolicy", None, dataset=inverted_pendulum_random, policy_kwargs=dict(net_arch=[64, 64]), seed=0, **settings
    ).learn(steps)
    random_return = float(np.mean(inverted_pendulum_random.storage.metadata["ref_min_score"]))
    result = evaluate_normalized(model, n_eval_episodes=10, seed=100)
    assert 3.0 < random_return < 8.0
    assert result.mean_return > 3 * random_return, result.mean_return
