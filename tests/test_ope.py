"""Off-policy evaluation: FQE against a closed-form value, checkpoint choice, the callback, save/load, bad input."""

from __future__ import annotations

import gymnasium as gym
import linear_quadratic as lq
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.logger import configure

from sb3_bcql import CQL, FQE, OPECallback, select_policy
from sb3_bcql.common.data import DatasetError
from sb3_bcql.evaluation.ope.fqe import FQEEstimate
from sb3_bcql.evaluation.ope.selection import RankedPolicy, mark_diverged

GAMMA = 0.9
#: the FQE settings of these tests: on this task lr 3e-4 fits within 4% in 3000 steps (1e-4 needs more)
FQE_SETTINGS = {"learning_rate": 3e-4, "gamma": GAMMA}
CQL_SETTINGS = {"seed": 0, "batch_size": 64, "gamma": GAMMA, "policy_kwargs": {"net_arch": [32, 32]}}


def lq_env() -> gym.Env:
    lq.register()
    return gym.make(lq.ENV_ID)


def linear_policy(gain: float) -> lq.LinearPolicy:
    env = lq_env()
    return lq.LinearPolicy(env.observation_space, env.action_space, gain=gain)


def discounted_rollout_value(model, n_episodes: int = 50) -> float:
    """The model's mean discounted return over 100 steps (gamma^100 < 3e-5: the infinite-horizon value)."""
    env = lq_env()
    values = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=1000 + episode)
        value, discount = 0.0, 1.0
        for _ in range(100):
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, *_ = env.step(action)
            value += discount * reward
            discount *= GAMMA
        values.append(value)
    return float(np.mean(values))


def test_fqe_matches_the_closed_form_value_and_ranks_policies_by_it(lq_random):
    # the exact value at the dataset's own initial states, -P * mean(s_0^2)
    starts = np.array([episode.observations[0, 0] for episode in lq_random.iterate_episodes()], dtype=np.float64)
    truth = {gain: lq.initial_value(gain, GAMMA) * 3 * np.mean(starts**2) for gain in (-0.6, 0.0)}
    ranking = select_policy({"gain 0": linear_policy(0.0), "gain -0.6": linear_policy(-0.6)}, lq_random, 3000,
                            **FQE_SETTINGS)  # fmt: skip
    assert ranking.names == ["gain -0.6", "gain 0"]  # -0.48 against -1.15
    for entry in ranking:
        gain = -0.6 if entry.name == "gain -0.6" else 0.0
        # measured: 2.6% and 3.8% off (target copied every 10 steps, clipped)
        assert entry.estimate.initial_value == pytest.approx(truth[gain], rel=0.06)
        assert 0 < entry.estimate.initial_value_std < 0.2
        assert entry.estimate.n_held_out == 20 and entry.estimate.n_episodes == 200
        assert entry.estimate.bellman_error is not None and entry.estimate.bellman_error < 0.01
        # rewards are <= 0 on this task: no value is above 0, and no fit here diverged
        assert entry.estimate.value_range[1] == 0.0 and entry.estimate.in_range and entry.reliable
    assert "gain -0.6" in str(ranking) and "initial value" in str(ranking[0].estimate)


def test_fqe_values_a_later_cql_checkpoint_higher_and_the_callback_leaves_training_unchanged(lq_random, tmp_path):
    model = CQL("MlpPolicy", None, dataset=lq_random, **CQL_SETTINGS)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    ope = OPECallback(eval_freq=500, n_steps=300, fqe_kwargs=FQE_SETTINGS)
    checkpoints = CheckpointCallback(250, str(tmp_path / "checkpoints"), name_prefix="cql")
    model.learn(1000, callback=[ope, checkpoints], log_interval=500)
    assert [steps for steps, _ in ope.evaluations] == [500, 1000]
    assert all(np.isfinite(estimate.initial_value) for _, estimate in ope.evaluations)
    logged = (tmp_path / "log" / "progress.csv").read_text()
    assert "ope/initial_value" in logged and "ope/bellman_error" in logged
    # the FQE seeds its own networks: the training run is the one it would have been without the callback
    plain = CQL("MlpPolicy", None, dataset=lq_random, **CQL_SETTINGS)
    plain.learn(1000)
    for ours, theirs in zip(model.policy.state_dict().values(), plain.policy.state_dict().values()):
        assert th.equal(ours, theirs)

    early, late = tmp_path / "checkpoints" / "cql_250_steps.zip", tmp_path / "checkpoints" / "cql_1000_steps.zip"
    truth = {path.stem: discounted_rollout_value(CQL.load(path)) for path in (early, late)}
    assert truth["cql_1000_steps"] > truth["cql_250_steps"] + 0.3  # measured: -0.98 against -1.62
    ranking = select_policy([early, late], lq_random, 2000, **FQE_SETTINGS)
    assert ranking.best == "cql_1000_steps"
    values = {entry.name: entry.estimate.initial_value for entry in ranking}
    assert values["cql_1000_steps"] > values["cql_250_steps"] + 0.2  # measured: -0.84 against -1.37


def test_select_policy_ranks_a_diverged_fit_last():
    def ranked(name, value, bellman, value_range=(-100.0, 100.0)):
        return RankedPolicy(name, FQEEstimate(value, 0.1, bellman, None, None, 0.0, 10, 1, 0.99, value_range))

    candidates = [ranked("a", 50.0, 1.0), ranked("b", 60.0, 1.5), ranked("diverged", 90.0, 40.0),
                  ranked("impossible", 250.0, 1.2)]  # fmt: skip
    with pytest.warns(UserWarning, match="diverged, impossible diverged"):
        mark_diverged(candidates, max_bellman_ratio=10.0)
    assert [c.reliable for c in candidates] == [True, True, False, False]
    with pytest.warns(UserWarning, match="fit of impossible diverged"):  # a looser rule trusts the first
        mark_diverged(candidates, max_bellman_ratio=100.0)
    assert [c.reliable for c in candidates] == [True, True, True, False]


def test_fqe_save_load_and_resume_are_exact(lq_random, tmp_path):
    def fqe():
        return FQE(linear_policy(-0.6), lq_random, seed=3, **FQE_SETTINGS)

    straight = fqe().learn(300)
    interrupted = fqe().learn(200)
    interrupted.save(tmp_path / "fqe")
    resumed = FQE.load(tmp_path / "fqe", dataset=lq_random)
    assert resumed.policy.evaluated.gain_tensor.item() == pytest.approx(-0.6)
    resumed.learn(100, reset_num_timesteps=False)
    for ours, theirs in zip(resumed.policy.state_dict().values(), straight.policy.state_dict().values()):
        assert th.equal(ours, theirs)
    assert resumed.estimate().initial_value == straight.estimate().initial_value
    # a loaded FQE predicts the evaluated policy's actions, and is refused by another algorithm's load
    obs = np.array([[0.5]], dtype=np.float32)
    assert resumed.predict(obs)[0] == pytest.approx(np.array([[-0.3]]), abs=1e-6)
    with pytest.raises(ValueError, match="holds a FQE model"):
        CQL.load(tmp_path / "fqe")
    with pytest.raises(DatasetError, match="no dataset to estimate on"):
        FQE.load(tmp_path / "fqe").estimate()


def test_fqe_takes_unsquashed_and_sampled_policies(lq_random):
    ppo = PPO("MlpPolicy", lq_env(), seed=0, device="cpu")  # a Gaussian whose actions SB3 clips
    fqe = FQE(ppo, lq_random, deterministic=False, seed=0)
    fqe.learn(50)
    estimate = fqe.estimate()
    assert np.isfinite(estimate.initial_value) and estimate.soft_opc is not None
    actions = fqe.policy.evaluated_actions(th.full((256, 1), 3.0), deterministic=False)
    assert actions.abs().max() <= 1.0  # clipped to the bounds, then scaled


def test_fqe_refuses_bad_input_before_any_work(lq_random, pendulum_random, handmade, tmp_path):
    with pytest.raises(DatasetError, match="observation space"):
        FQE(linear_policy(-0.6), pendulum_random)  # a 1-d policy on Pendulum's 3-d data
    with pytest.raises(TypeError, match="SB3 model"):
        FQE(lambda obs: obs, lq_random)
    for setting in ({"learning_rate": float("nan")}, {"gamma": float("nan")}, {"held_out_fraction": 1.0},
                    {"target_update_interval": 0}, {"tau": 0.0}):  # fmt: skip
        with pytest.raises(ValueError):
            FQE(linear_policy(-0.6), lq_random, **setting)
        with pytest.raises(ValueError):  # select_policy and the callback check before they fit anything
            select_policy([tmp_path / "missing.zip"], lq_random, **setting)
        with pytest.raises(ValueError):
            OPECallback(fqe_kwargs=setting)
    with pytest.raises(ValueError, match="max_bellman_ratio"):
        select_policy([linear_policy(-0.6)], lq_random, max_bellman_ratio=0.5)
    with pytest.raises(FileNotFoundError, match="no saved model"):
        select_policy([tmp_path / "missing.zip"], lq_random)
    with pytest.raises(DatasetError, match="at least one episode to fit on"):
        FQE(PPO("MlpPolicy", "Pendulum-v1", device="cpu"), handmade, held_out_fraction=0.9)  # 3 episodes
    assert not hasattr(FQE, "finetune")  # FQE evaluates a fixed policy: it has no online phase
    with pytest.raises(DatasetError, match="give `dataset=`"):
        PPO("MlpPolicy", lq_env(), n_steps=64, batch_size=64).learn(64, callback=OPECallback(eval_freq=1))
