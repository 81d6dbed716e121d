"""Offline RL for Discrete actions: the contract every discrete algorithm keeps (as ``test_algorithms`` for the
continuous ones), DiscreteCQL's penalty against its closed form, BCQ's restriction, the discrete datasets, the
continuation online as SB3's own DQN and QR-DQN, and the continuous-only features' refusals."""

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
from sb3_contrib import QRDQN
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.logger import configure

from sb3_bcql import CQL, DatasetError, DiscreteBC, DiscreteBCQ, DiscreteCQL, evaluate_normalized
from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import load_transitions
from sb3_bcql.registry import ALGORITHMS

DISCRETE = [entry for entry in ALGORITHMS if entry.discrete]
ENTRIES = pytest.mark.parametrize("entry", DISCRETE, ids=[entry.name for entry in DISCRETE])
SMALL = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, seed=0)


def flat(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()])


def test_the_discrete_algorithms_are_registered():
    assert [entry.name for entry in DISCRETE] == ["DiscreteCQL", "DiscreteBCQ", "DiscreteBC"]


@ENTRIES
def test_learns_logs_and_predicts_action_indices(entry, cartpole_random, tmp_path):
    model = entry.load()("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    before = flat(model.policy).clone()
    model.learn(20, log_interval=10)
    assert model.num_timesteps == 20 and model._n_updates == 20
    assert not th.equal(before, flat(model.policy))
    logged = (tmp_path / "progress.csv").read_text().splitlines()
    header = logged[0].split(",")
    losses = [name for name in header if name.startswith("train/") and name.endswith("loss")]
    assert losses, header
    for row in logged[1:]:
        values = dict(zip(header, row.split(",")))
        assert all(math.isfinite(float(values[name])) for name in losses if values[name])
    obs = np.random.default_rng(0).normal(size=(9, 4)).astype(np.float32)
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert actions.shape == (9,) and actions.dtype.kind == "i" and set(actions) <= {0, 1}
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == () and int(single) in (0, 1)


@ENTRIES
def test_the_buffer_holds_the_data_actions_as_indices(entry, cartpole_random):
    model = entry.load()("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    transitions = load_transitions(cartpole_random)
    buffer = model.replay_buffer
    assert buffer.actions.dtype == th.int64 and buffer.actions.shape == (transitions.n_steps, 1)
    np.testing.assert_array_equal(buffer.actions[:, 0].numpy(), transitions.actions.astype(np.int64))


@ENTRIES
def test_save_load_keeps_predictions_and_the_normalisation(entry, cartpole_random, tmp_path):
    cls = entry.load()
    model = cls("MlpPolicy", None, dataset=cartpole_random, normalize_observations=True, **SMALL).learn(10)
    model.save(tmp_path / "model")
    loaded = cls.load(tmp_path / "model")
    assert loaded.replay_buffer is None and loaded.dataset_id == cartpole_random.id
    raw = np.random.default_rng(2).normal(size=(50, 4)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(raw, deterministic=True)[0], model.predict(raw, deterministic=True)[0])
    assert th.equal(loaded.obs_normalizer.mean, model.obs_normalizer.mean)
    assert not th.allclose(loaded.obs_normalizer.std, th.ones(4))


@ENTRIES
def test_a_run_resumed_from_a_checkpoint_is_the_straight_run(entry, cartpole_random, tmp_path):
    cls = entry.load()
    settings = dict(SMALL, **({"target_update_interval": 7} if "target_update_interval" in cls.setting_names() else {}))
    straight = cls("MlpPolicy", None, dataset=cartpole_random, **settings)
    straight.learn(30, callback=CheckpointCallback(15, str(tmp_path), name_prefix="ckpt"))
    resumed = cls.load(tmp_path / "ckpt_15_steps", dataset=cartpole_random)
    resumed.learn(15, reset_num_timesteps=False)
    assert resumed.num_timesteps == 30 == straight.num_timesteps
    assert th.equal(flat(resumed.policy), flat(straight.policy))


@ENTRIES
def test_bad_settings_are_refused_before_the_dataset_is_opened(entry):
    cls = entry.load()
    names = inspect.signature(cls.__init__).parameters
    numeric = [name for name, p in names.items() if isinstance(p.default, float) and not isinstance(p.default, bool)]
    assert len(numeric) >= 2, numeric
    for name in numeric:
        with pytest.raises(ValueError, match=name) as error:
            cls("MlpPolicy", None, dataset="missing/nothing/here-v0", **{name: float("nan")})
        assert not isinstance(error.value, DatasetError), name


@ENTRIES
def test_a_continuous_dataset_is_refused_naming_the_continuous_algorithms(entry, pendulum_random):
    with pytest.raises(DatasetError, match=r"takes Discrete actions.*Box\(.*Train an algorithm for Box actions"):
        entry.load()("MlpPolicy", None, dataset=pendulum_random, **SMALL)


@ENTRIES
def test_the_zoo_trains_it_from_its_hyperparameter_file(entry, cartpole_random, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.train", "--algo", entry.zoo_name, "--env", "CartPole-v1"]
        + ["--dataset", "random", "-n", "20", "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]
        + ["-params", "policy_kwargs:dict(net_arch=[16, 16])", "batch_size:16"],
        cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    model = entry.load().load(tmp_path / "logs" / entry.zoo_name / "CartPole-v1_1" / "CartPole-v1.zip")
    assert model.num_timesteps == 20 and model.batch_size == 16


def test_continuous_algorithms_refuse_a_discrete_dataset_naming_the_discrete_ones(cartpole_random):
    with pytest.raises(DatasetError, match=r"CQL takes Box actions.*Discrete\(2\).*`discrete` is True"):
        CQL("MlpPolicy", None, dataset=cartpole_random)
    model = CQL("MlpPolicy", None, dataset=None, _init_setup_model=False)
    assert model.replay_buffer is None  # nothing was built for the refused dataset


def test_attacks_refuse_a_discrete_model(cartpole_random):
    from sb3_bcql.evaluation.attacks import AdversarialObservation

    model = DiscreteCQL("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    with pytest.raises(ValueError, match="continuous"):
        AdversarialObservation(gym.make("CartPole-v1"), model, epsilon=0.1, attack="min_q", steps=2)


# ------------------------------------------------------------------ the losses
def fixed_batch(n: int = 6, seed: int = 0) -> OfflineSamples:
    generator = th.Generator().manual_seed(seed)
    return OfflineSamples(
        observations=th.randn(n, 4, generator=generator),
        actions=th.randint(2, (n, 1), generator=generator),
        next_observations=th.randn(n, 4, generator=generator),
        dones=(th.rand(n, 1, generator=generator) < 0.3).float(),
        rewards=th.randn(n, 1, generator=generator),
    )


def test_discrete_cql_penalty_is_its_closed_form(cartpole_random):
    model = DiscreteCQL("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    batch = fixed_batch()
    with th.no_grad():
        q = model.policy.q_values(batch.observations).double()
    by_hand = np.mean(
        [math.log(sum(math.exp(v) for v in row)) - row[int(a)] for row, a in zip(q.tolist(), batch.actions[:, 0])]
    )
    assert model.conservative_penalty(q, batch.actions).item() == pytest.approx(by_hand, rel=1e-10)
    # the penalty falls when the data's action's value rises and the others' fall: its gradient's sign
    q = q.clone().requires_grad_(True)
    model.conservative_penalty(q, batch.actions).backward()
    data = th.zeros_like(q, dtype=th.bool).scatter_(1, batch.actions, True)
    assert (q.grad[data] < 0).all() and (q.grad[~data] > 0).all()


def test_discrete_cql_td_target_is_double_dqn(cartpole_random):
    model = DiscreteCQL("MlpPolicy", None, dataset=cartpole_random, gamma=0.9, **SMALL)
    with th.no_grad():  # a target that differs from the online network, so that the two choices differ
        for p in model.policy.q_net_target.parameters():
            p.add_(th.randn_like(p))
    batch = fixed_batch(64)
    loss, _ = model._td_loss(batch)
    with th.no_grad():
        q = model.policy.q_net(batch.observations).gather(1, batch.actions)
        a_star = model.policy.q_net(batch.next_observations).argmax(1, keepdim=True)
        next_q = model.policy.q_net_target(batch.next_observations).gather(1, a_star)
        y = batch.rewards + 0.9 * (1 - batch.dones) * next_q
    assert loss.item() == pytest.approx(th.nn.functional.smooth_l1_loss(q, y).item(), rel=1e-6)
    model.double_q = False
    plain, _ = model._td_loss(batch)
    assert plain.item() != pytest.approx(loss.item())


def test_quantile_policy_trains_on_quantiles_and_acts_on_their_mean(cartpole_random):
    model = DiscreteCQL(
        "QRMlpPolicy", None, dataset=cartpole_random, **{**SMALL, "policy_kwargs": dict(net_arch=[16], n_quantiles=5)}
    )
    obs = th.randn(8, 4)
    with th.no_grad():
        z = model.policy.quantiles(obs)
    assert z.shape == (8, 5, 2)
    np.testing.assert_array_equal(model.policy._predict(obs).numpy(), z.mean(1).argmax(1).numpy())
    model.learn(10)
    assert math.isfinite(model._td_loss(fixed_batch())[0].item())


def test_bcq_acts_only_among_actions_the_data_makes_likely(cartpole_random):
    model = DiscreteBCQ("MlpPolicy", None, dataset=cartpole_random, bcq_threshold=0.5, **SMALL)
    obs = th.randn(256, 4)
    policy = model.policy
    with th.no_grad():
        probabilities = policy.imitation_logits(obs).softmax(1)
        q = policy.q_net(obs)
        actions = policy._predict(obs)
    ratio = probabilities / probabilities.max(1, keepdim=True).values
    chosen_ratio = ratio.gather(1, actions[:, None]).squeeze(1)
    assert (chosen_ratio > 0.5).all()
    free = (ratio > 0.5).all(1)  # both allowed: the greedy action
    np.testing.assert_array_equal(actions[free].numpy(), q[free].argmax(1).numpy())
    assert th.equal(actions[~free], probabilities[~free].argmax(1))  # one allowed: the most likely
    policy.threshold = 1.0  # the most likely action only: imitation
    assert th.equal(policy._predict(obs), probabilities.argmax(1))


# ------------------------------------------------------------------ learning
#: the settings and steps of the tiny discrete task; its returns, seeds 0-2, are in benchmarks/README.md ("The
#: learning tests' margins")
DISCRETE_LEARNING = dict(
    learning_rate=1e-3, batch_size=64, normalize_observations=True, policy_kwargs=dict(net_arch=[64, 64])
)
OWN = {
    "DiscreteCQL": dict(target_update_interval=100),
    # the data's controller action has probability 0.75 and the other 0.25: at BCQ's usual 0.3 both pass (BCQ is then
    # double DQN on the data, which learns and unlearns here: 485, 286, 104 at 4000 steps); 0.5 keeps the likely one
    "DiscreteBCQ": dict(target_update_interval=100, bcq_threshold=0.5),
}


@ENTRIES
def test_learns_above_its_data_on_the_tiny_discrete_task(entry, cartpole_noisy):
    """On CartPole data of a hand-made controller that acts at random half the time (its episodes return about 147),
    each algorithm's greedy policy balances far longer: the bar is 300 (the controller alone returns 500)."""
    settings = dict(DISCRETE_LEARNING, seed=0, **OWN.get(entry.name, {}))
    model = entry.load()("MlpPolicy", None, dataset=cartpole_noisy, **settings).learn(2000)
    result = evaluate_normalized(model, n_eval_episodes=5, seed=0)
    assert result.mean_return > 300, result


# ------------------------------------------------------------------ data and continuation
def test_a_discrete_dataset_keeps_its_exact_steps(cartpole_random):
    transitions = load_transitions(cartpole_random)
    episodes = list(cartpole_random.iterate_episodes())
    assert transitions.n_steps == sum(len(e.actions) for e in episodes) == 3000
    first = episodes[0]
    assert len(first.observations) == len(first.actions) + 1 and first.actions.dtype.kind == "i"
    start = transitions.obs_index[0]
    np.testing.assert_array_equal(transitions.observations[start : start + len(first.observations)], first.observations)
    model = DiscreteCQL("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    batch = model.replay_buffer._get_samples(th.arange(len(first.actions)))
    np.testing.assert_array_equal(batch.next_observations.numpy(), first.observations[1:])
    assert batch.dones[:-1].sum() == 0 and batch.dones[-1].item() == float(first.terminations[-1])
    refs = cartpole_random.storage.metadata
    assert refs["ref_max_score"] == 500.0 and 15 < refs["ref_min_score"] < 30  # CartPole's maximum; random's mean


def test_a_dataset_of_bad_action_indices_is_refused(cartpole_random, tmp_path):
    from sb3_bcql.common.data import TransitionArrays, check_discrete_actions

    transitions = load_transitions(cartpole_random)
    broken = TransitionArrays(**{**vars(transitions), "actions": transitions.actions.copy()})
    broken.actions[7] = 2.0
    with pytest.raises(
        DatasetError, match=r"1 of the 3000 actions .* at step 7: 2\); each must be an integer from 0 to 1"
    ):
        check_discrete_actions(broken, gym.spaces.Discrete(2), "x")


@pytest.mark.parametrize("policy, sb3_class", [("MlpPolicy", DQN), ("QRMlpPolicy", QRDQN)])
def test_a_discrete_cql_continues_online_as_sb3s_own_algorithm(policy, sb3_class, cartpole_random, tmp_path):
    from sb3_bcql import export_sb3

    kwargs = dict(net_arch=[16, 16]) | ({"n_quantiles": 5} if policy == "QRMlpPolicy" else {})
    model = DiscreteCQL(
        policy, None, dataset=cartpole_random, normalize_observations=True, **{**SMALL, "policy_kwargs": kwargs}
    )
    model.learn(200)
    path = export_sb3(model, tmp_path / "dqn", env="CartPole-v1")
    exported = sb3_class.load(path, env=gym.make("CartPole-v1"))
    assert type(exported) is sb3_class
    raw = np.random.default_rng(3).normal(size=(200, 4)).astype(np.float32) * 2
    np.testing.assert_array_equal(
        exported.predict(raw, deterministic=True)[0], model.predict(raw, deterministic=True)[0]
    )
    exported.learn(300)  # SB3's own online loop: explores, fills its buffer, trains
    assert exported.num_timesteps >= 300 and exported.replay_buffer.size() >= 300


def test_bc_and_bcq_are_not_exported_as_dqn(cartpole_random, tmp_path):
    from sb3_bcql import export_sb3

    for cls in (DiscreteBCQ, DiscreteBC):
        model = cls("MlpPolicy", None, dataset=cartpole_random, **SMALL)
        with pytest.raises(ValueError, match=cls.__name__):
            export_sb3(model, tmp_path / cls.__name__)
        assert not (tmp_path / f"{cls.__name__}.zip").exists()


# ------------------------------------------------------------------ off-policy evaluation
def test_fqe_values_a_saved_discrete_model_and_sb3s_dqn(cartpole_random, tmp_path):
    from sb3_bcql import FQE

    model = DiscreteCQL("MlpPolicy", None, dataset=cartpole_random, **SMALL).learn(10)
    model.save(tmp_path / "model")
    dqn = DQN("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=dict(net_arch=[8]), seed=0)
    dqn.save(tmp_path / "dqn")
    for source, policy_class in (
        (tmp_path / "model.zip", type(model.policy)),
        (tmp_path / "dqn.zip", type(dqn.policy)),
    ):
        fqe = FQE(source, cartpole_random, policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, seed=0)
        assert type(fqe.policy.evaluated) is policy_class
        assert fqe.replay_buffer.actions.dtype == th.int64
        estimate = fqe.learn(20).estimate(n_bootstrap=20)
        assert math.isfinite(estimate.initial_value) and math.isfinite(estimate.bellman_error)
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(fqe.predict(obs, deterministic=True)[0], dqn.predict(obs, deterministic=True)[0])
    by_action = [fqe.q_values(obs, np.full(5, a)) for a in (0, 1)]
    assert not np.allclose(by_action[0], by_action[1])  # the critic reads which action


def test_select_policy_ranks_a_balancing_policy_above_a_random_one(cartpole_noisy, cartpole_random):
    """FQE on the controller's noisy data: a policy that balances (500 a return; discounted about 99) is valued
    above one cloned from uniform random data (about 22 a return)."""
    from sb3_bcql import select_policy

    good = DiscreteBC("MlpPolicy", None, dataset=cartpole_noisy, seed=0).learn(1000)
    bad = DiscreteBC("MlpPolicy", None, dataset=cartpole_random, seed=0).learn(1000)
    ranking = select_policy(
        {"balancing": good, "random": bad}, cartpole_noisy, 3000, seed=0, policy_kwargs=dict(net_arch=[64, 64])
    )
    assert ranking.best == "balancing", ranking


def test_importance_sampling_refuses_discrete_data_pointing_to_fqe(cartpole_random):
    from sb3_bcql.evaluation.ope.importance import importance_estimate

    model = DiscreteBC("MlpPolicy", None, dataset=cartpole_random, **SMALL)
    with pytest.raises(DatasetError, match="Value Discrete-action policies with FQE"):
        importance_estimate(model, cartpole_random)


# ------------------------------------------------------------------ MiniGrid
@pytest.fixture(scope="module")
def babyai_expert(minari_root):
    """2000 steps of the BabyAI bot on GoToRedBallGrey, image observations (about 350 short episodes)."""
    pytest.importorskip("minigrid", reason="MiniGrid datasets need minigrid (in the tests extra)")
    from sb3_bcql.datasets.minigrid import build_minigrid_datasets

    return build_minigrid_datasets(
        "BabyAI-GoToRedBallGrey-v0", ["expert", "medium", "random"], n_steps=2000, namespace="grid"
    )


def test_a_minigrid_dataset_is_the_bots_with_image_observations(babyai_expert):
    expert, random = babyai_expert["expert"], babyai_expert["random"]
    assert expert.observation_space == gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)
    assert expert.action_space == gym.spaces.Discrete(7) and expert.total_steps == 2000
    low, high = expert.storage.metadata["ref_min_score"], expert.storage.metadata["ref_max_score"]
    assert 0 <= low < 0.3 < 0.8 < high <= 1  # random actions rarely reach the ball in 64 steps; the bot does fast
    episodes = list(expert.iterate_episodes())
    assert all(len(e.observations) == len(e.actions) + 1 for e in episodes)
    assert sum(bool(e.terminations[-1]) for e in episodes[:-1]) == len(episodes) - 1  # the bot reaches the ball
    env = gym.make(expert.env_spec.id)  # the registered image task, made again from the dataset's id
    assert env.observation_space == expert.observation_space
    # the medium level's bot takes a random action 80 % of the time: about 46 over 200 episodes
    assert (
        evaluate_dataset_score(random)
        < evaluate_dataset_score(babyai_expert["medium"])
        < evaluate_dataset_score(expert)
    )


def evaluate_dataset_score(dataset) -> float:
    from sb3_bcql import evaluate_dataset

    return float(evaluate_dataset(dataset).mean_normalized)


def test_discrete_cql_learns_from_the_bots_data(babyai_expert):
    """From 2000 of the bot's steps, 3000 gradient steps: 62, 67 and 54 normalised (seeds 0-2; behaviour cloning of
    the same data with the same steps: 10-16, the bot planning on the full grid where the policy sees 7x7 cells)."""
    model = DiscreteCQL(
        "MlpPolicy", None, dataset=babyai_expert["expert"], learning_rate=1e-3, batch_size=64, seed=0,
        target_update_interval=100, policy_kwargs=dict(net_arch=[64, 64]),
    )  # fmt: skip
    model.learn(3000)
    assert evaluate_normalized(model, n_eval_episodes=20, seed=0).mean_normalized > 30


def test_the_bot_records_babyai_tasks_only(minari_root):
    pytest.importorskip("minigrid", reason="MiniGrid datasets need minigrid (in the tests extra)")
    from sb3_bcql.datasets.minigrid import build_minigrid_datasets

    with pytest.raises(ValueError, match="BabyAI bot records BabyAI missions.*record_dataset"):
        build_minigrid_datasets("MiniGrid-DoorKey-5x5-v0", ["expert"], n_steps=10)
    env = gym.make("sb3_bcql/MiniGrid-DoorKey-5x5-Image-v0")  # registered all the same, for agents' recordings
    assert env.observation_space.shape == (7, 7, 3) and env.action_space == gym.spaces.Discrete(7)


def minari_style_minigrid_dataset(dataset_id: str, task: str, episodes: int, image_shape=(7, 7, 3)) -> None:
    """A dataset as Minari's public ``minigrid/*/optimal-v0`` are made: the BabyAI bot's episodes with MiniGrid's
    Dict observations, the mission as a Text space (written with Minari's own writer, without this package)."""
    import minari
    from gymnasium.spaces.text import alphanumeric
    from minari.data_collector import EpisodeBuffer
    from minigrid.utils.baby_ai_bot import BabyAIBot

    env = gym.make(task)
    rows, cols, _ = image_shape
    space = gym.spaces.Dict({
        "direction": env.observation_space["direction"],
        "image": gym.spaces.Box(0, 255, image_shape, np.uint8),
        "mission": gym.spaces.Text(max_length=256, charset=str(alphanumeric) + " "),
    })  # fmt: skip
    buffers = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=episode)
        bot, seen, actions, rewards, ends = BabyAIBot(env.unwrapped), [obs], [], [], []
        done = False
        while not done:
            action = bot.replan()
            obs, reward, terminated, truncated, _ = env.step(action)
            seen.append(obs)
            actions.append(action)
            rewards.append(reward)
            ends.append((terminated, truncated))
            done = terminated or truncated
        buffers.append(EpisodeBuffer(
            id=episode,
            observations={"direction": np.array([o["direction"] for o in seen]),
                          "image": np.stack([o["image"][:rows, :cols] for o in seen]),
                          "mission": [o["mission"] for o in seen]},
            actions=np.array(actions), rewards=np.array(rewards),
            terminations=np.array([t for t, _ in ends]), truncations=np.array([u for _, u in ends]),
        ))  # fmt: skip
    minari.create_dataset_from_buffers(
        dataset_id, buffers, env=env.spec, algorithm_name="BabyAI bot", author="test", author_email="test@test",
        code_permalink="test", observation_space=space, action_space=env.action_space,
    )  # fmt: skip


def test_a_minari_minigrid_dataset_of_dict_observations_becomes_one_of_its_images(minari_root, tmp_path):
    pytest.importorskip("minigrid", reason="MiniGrid datasets need minigrid (in the tests extra)")
    import minari

    from sb3_bcql.datasets import image_only_dataset

    task = "BabyAI-GoToRedBallNoDists-v0"  # not among the image envs registered at import
    source_id = "minigrid/BabyAI-GoToRedBallNoDists/optimal-v0"
    minari_style_minigrid_dataset(source_id, task, episodes=8)
    source = minari.load_dataset(source_id)
    with pytest.raises(DatasetError, match=f"python -m sb3_bcql.datasets image-only {source_id}"):
        DiscreteBC("MlpPolicy", None, dataset=source_id)
    converted = image_only_dataset(source_id, "test/babyai-nodists/optimal-image-v0")
    assert converted.observation_space == gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)
    assert converted.env_spec.id == "sb3_bcql/BabyAI-GoToRedBallNoDists-Image-v0"
    assert converted.total_steps == source.total_steps and converted.total_episodes == 8
    for before, after in zip(source.iterate_episodes(), converted.iterate_episodes()):
        np.testing.assert_array_equal(after.observations, before.observations["image"])
        np.testing.assert_array_equal(after.actions, before.actions)
        np.testing.assert_array_equal(after.rewards, before.rewards)
    # in a process that never registered that image env, the dataset's env is made again from its id
    script = (
        "import minari, gymnasium as gym; from sb3_bcql import DiscreteBC; "
        "m = DiscreteBC('MlpPolicy', None, dataset='test/babyai-nodists/optimal-image-v0'); m.learn(20); "
        "from sb3_bcql.common.data import dataset_env_spec; "
        "env = gym.make(dataset_env_spec(minari.load_dataset('test/babyai-nodists/optimal-image-v0')).id); "
        "obs, _ = env.reset(seed=0); print(obs.shape, m.predict(obs)[0] in range(7))"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0 and "(7, 7, 3) True" in result.stdout, result.stderr[-2000:]


def test_image_only_refuses_other_observations_and_warns_of_changing_missions(minari_root):
    pytest.importorskip("minigrid", reason="MiniGrid datasets need minigrid (in the tests extra)")
    from sb3_bcql.datasets import image_only_dataset

    minari_style_minigrid_dataset("minigrid/BabyAI-GoToRedBall/fullobs-like-v0", "BabyAI-GoToRedBall-v0", 2,
                                  image_shape=(5, 5, 3))  # fmt: skip
    with pytest.raises(DatasetError, match=r"an 'image' of its \(7, 7, 3\) egocentric view"):
        image_only_dataset("minigrid/BabyAI-GoToRedBall/fullobs-like-v0", "test/babyai/x-v0")
    result = subprocess.run(
        [sys.executable, "-m", "sb3_bcql.datasets", "image-only", "minigrid/BabyAI-GoToRedBall/fullobs-like-v0",
         "--id", "test/babyai/x-v0"], capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode == 2 and "egocentric view" in result.stderr and "Traceback" not in result.stderr
    minari_style_minigrid_dataset("minigrid/BabyAI-GoToLocal/optimal-v0", "BabyAI-GoToLocal-v0", 6)
    with pytest.warns(UserWarning, match="different missions"):  # "go to the red ball", "go to a green key", ...
        image_only_dataset("minigrid/BabyAI-GoToLocal/optimal-v0", "test/babyai-gotolocal/optimal-image-v0")
