"""Online fine-tuning in SB3's loop: the online buffer, mixed batches, env steps, resume, Cal-QL."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv
from test_zoo import CONF, TINY, run_cli

from sb3_bcql import BCQL, CQL, CalQL
from sb3_bcql.common.buffers import OfflineSamples, OnlineReplayBuffer, discounted_returns_to_go
from sb3_bcql.common.data import DatasetError

#: the online episodes' index starts here, so that a row's first observation tells where it came from
ONLINE = 100
SMALL = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16, "seed": 0, "normalize_observations": False}


class StepEnv(gym.Env):
    """Pendulum's spaces; the observation is ``[episode, step, 0.5]``, the reward ``10 * episode + step``.

    Even episodes terminate after 4 steps, odd ones are truncated after 6 (a time limit).
    """

    def __init__(self, first_episode: int = ONLINE):
        pendulum = gym.make("Pendulum-v1")
        self.observation_space, self.action_space = pendulum.observation_space, pendulum.action_space
        self.episode, self.t = first_episode - 1, 0

    def _obs(self) -> np.ndarray:
        return np.array([self.episode, self.t, 0.5], dtype=np.float32)

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self._obs(), {}

    def step(self, action):  # type: ignore[no-untyped-def]
        reward = float(10 * self.episode + self.t)
        self.t += 1
        even = self.episode % 2 == 0
        return self._obs(), reward, even and self.t == 4, (not even) and self.t == 6, {}


def model_on(dataset, cls=CQL, **kwargs):  # type: ignore[no-untyped-def]
    return cls("MlpPolicy", None, dataset, **{**SMALL, **kwargs})


def flat(module: th.nn.Module) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in module.parameters()])


def test_online_buffer_holds_what_the_env_produced(handmade):
    model = model_on(handmade)
    model.finetune(StepEnv(), 20, learning_starts=20)  # no training: only collection
    buffer = model.online_buffer
    assert buffer.size() == 20 and model.replay_buffer.size() == handmade.total_steps  # the dataset untouched
    obs, next_obs = buffer.observations[:20, 0], buffer.next_observations[:20, 0]
    episode, step = obs[:, 0].astype(int), obs[:, 1].astype(int)
    assert list(episode[:10]) == [100] * 4 + [101] * 6 and list(step[:10]) == [0, 1, 2, 3, 0, 1, 2, 3, 4, 5]
    assert np.array_equal(next_obs[:, 0], obs[:, 0]) and np.array_equal(next_obs[:, 1], obs[:, 1] + 1)  # true finals
    np.testing.assert_array_equal(buffer.rewards[:20, 0], 10 * episode + step)
    terminations = buffer.dones[:20, 0] * (1 - buffer.timeouts[:20, 0])
    ends = (step == 3) & (episode % 2 == 0)
    np.testing.assert_array_equal(terminations, ends.astype(np.float32))  # a time limit is no termination
    assert np.abs(buffer.actions[:20]).max() <= 1.0  # stored scaled, as SB3 does


def test_online_returns_to_go_are_those_of_finished_episodes(handmade):
    model = model_on(handmade, gamma=0.5)
    model.finetune(StepEnv(), 12, learning_starts=12)  # episodes 100 (4 steps), 101 (6), and 2 steps of 102
    returns = model.online_buffer.returns_to_go[:12, 0]
    rewards = model.online_buffer.rewards[:12, 0].astype(np.float64)
    for start, length in ((0, 4), (4, 6)):
        expected = [
            sum(0.5**k * rewards[t + k] for k in range(start + length - t)) for t in range(start, start + length)
        ]
        np.testing.assert_allclose(returns[start : start + length], expected, rtol=1e-6)
    assert np.all(np.isneginf(returns[10:]))  # episode 102 has not finished: no bound yet


@pytest.mark.parametrize("fraction", [0.0, 0.25, 1.0])
def test_batches_hold_the_asked_fraction_of_offline_rows(handmade, fraction, monkeypatch):
    model = model_on(handmade)
    batches = []
    update = model._update
    monkeypatch.setattr(model, "_update", lambda batch: (batches.append(batch), update(batch))[1])
    model.finetune(StepEnv(), 8, offline_fraction=fraction)
    assert len(batches) == 8
    for batch in batches:
        online = batch.observations[:, 0] >= ONLINE
        n_offline = round(fraction * 16)
        assert not online[:n_offline].any() and online[n_offline:].all()
        assert batch.observations.dtype == th.float32 and batch.observations.shape == (16, 3)


def test_online_rows_are_normalised_as_the_dataset_is(handmade, monkeypatch):
    model = model_on(handmade, normalize_observations=True, reward_scale=2.0, reward_bias=-1.0)
    batches = []
    update = model._update
    monkeypatch.setattr(model, "_update", lambda batch: (batches.append(batch), update(batch))[1])
    model.finetune(StepEnv(), 3, offline_fraction=0.0)
    normalizer = model.policy.obs_normalizer
    raw = batches[-1].observations * normalizer.std + normalizer.mean
    assert th.all(raw[:, 0].round() >= ONLINE)  # normalised with the saved statistics
    episode, step = raw[:, 0].round(), raw[:, 1].round()
    th.testing.assert_close(batches[-1].rewards.squeeze(1), 2.0 * (10 * episode + step) - 1.0)


def test_env_steps_are_counted_and_callbacks_see_them(handmade):
    class Count(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen: list[int] = []

        def _on_step(self) -> bool:
            self.seen.append(self.num_timesteps)
            self.phases = {*getattr(self, "phases", set()), self.model.phase}
            return True

    offline = Count()
    model = model_on(handmade).learn(5, callback=offline)
    assert offline.phases == {"offline"} and model.phase == "offline"
    count = Count()
    vec_env = DummyVecEnv([StepEnv, lambda: StepEnv(first_episode=1000)])
    model.finetune(vec_env, 20, callback=count, train_freq=2, gradient_steps=3)
    assert model.num_timesteps == 25  # continues from the 5 offline steps; 2 envs step together
    assert count.seen == list(range(7, 26, 2))
    assert model.online_buffer.n_envs == 2 and model.online_buffer.size() == 10  # 10 steps of 2 envs, all kept
    assert model._n_updates == 5 + 3 * 5  # 3 gradient steps every 2 steps of the VecEnv
    assert model.finetune_start_timesteps == 5
    assert count.phases == {"finetune"} and model.phase == "offline"  # the phase while finetune() runs
    model.finetune(vec_env, 4, reset_num_timesteps=True)
    assert model.num_timesteps == 4


def test_offline_fraction_one_matches_offline_training(handmade):
    offline = model_on(handmade).learn(12)
    online = model_on(handmade).finetune(StepEnv(), 12, offline_fraction=1.0, train_freq=1, gradient_steps=1)
    assert online._n_updates == offline._n_updates == 12
    assert th.equal(flat(online.policy), flat(offline.policy))


def test_save_and_load_mid_finetuning_continues_identically(handmade, tmp_path):
    model = model_on(handmade).learn(4)
    vec_env = DummyVecEnv([StepEnv])
    model.finetune(vec_env, 7, buffer_size=50)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "online.pkl")
    env_at_save = copy.deepcopy(vec_env)
    model.finetune(vec_env, 9)

    loaded = CQL.load(tmp_path / "model", env=env_at_save, force_reset=False, dataset=handmade)
    loaded.load_replay_buffer(tmp_path / "online.pkl")
    loaded.finetune(loaded.env, 9)
    assert loaded.num_timesteps == model.num_timesteps == 20
    assert th.equal(flat(loaded.policy), flat(model.policy))
    assert np.array_equal(loaded.online_buffer.observations, model.online_buffer.observations)


def test_bcql_finetunes_with_its_boundary_term_and_its_generator_frozen(handmade, monkeypatch):
    model = model_on(handmade, BCQL, reference_policy="bc", reference_steps=2, generator_steps=2).learn(3)
    generator = flat(model.generator).clone()
    terms = []
    regularizer = model._actor_regularizer
    monkeypatch.setattr(
        model, "_actor_regularizer", lambda batch: terms.append(regularizer(batch)[0]) or (terms[-1], {})
    )
    model.finetune(StepEnv(), 6, offline_fraction=0.5)
    assert len(terms) == 6 and all(term is not None and term.requires_grad for term in terms)
    assert th.equal(flat(model.generator), generator)


def test_finetune_alpha_and_lambda_apply_to_the_online_phase_only(handmade, monkeypatch):
    model = BCQL(
        "MlpPolicy", None, handmade, reference_policy="bc", reference_steps=2, generator_steps=2,
        cql_alpha=5.0, finetune_cql_alpha=0.5, boundary_weight=1.0, finetune_boundary_weight=0.0, **SMALL,
    ).learn(2)  # fmt: skip
    seen = []
    update = model._update
    monkeypatch.setattr(model, "_update", lambda batch: (seen.append(model._cql_alpha_tensor.item()), update(batch))[1])
    terms = []
    regularizer = model._actor_regularizer
    monkeypatch.setattr(
        model, "_actor_regularizer", lambda batch: terms.append(regularizer(batch)[0]) or (terms[-1], {})
    )
    model.finetune(StepEnv(), 3)
    assert seen == [0.5] * 3 and terms == [None] * 3  # lambda 0 online: no boundary term
    model.learn(2)
    assert seen[3:] == [5.0] * 2 and all(term is not None for term in terms[3:])


def test_offline_returns_to_go_by_hand(handmade):
    model = model_on(handmade, CalQL, gamma=0.5)
    episodes = list(handmade.storage.get_episodes(handmade.episode_indices))
    expected = []
    for episode in episodes:
        rewards = episode["rewards"]
        expected += [sum(0.5**k * rewards[t + k] for k in range(len(rewards) - t)) for t in range(len(rewards))]
    np.testing.assert_allclose(model.replay_buffer.returns_to_go.numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(discounted_returns_to_go(np.ones(3), np.array([0, 0, 1], bool), 0.5), [1.75, 1.5, 1])


@pytest.mark.parametrize("next_actions", [True, False])
def test_calql_bound_raises_the_policy_actions_values_to_the_returns(handmade, next_actions):
    model = model_on(handmade, CalQL, calql_bound_next_actions=next_actions)
    plain = model_on(handmade)  # CQL: the same step without the bound
    for cql in (model, plain):
        for critic in cql.critic.q_networks:  # Q(s, a) = 1 everywhere: a hand-computable critic
            for parameter in critic.parameters():
                parameter.data.zero_()
            critic[-1].bias.data.fill_(1.0)
    obs = th.zeros(4, 3)
    actions = th.zeros(4, 1)
    mean, log_std = th.zeros(8, 1), th.zeros(8, 1)
    batch = OfflineSamples(obs, actions, obs, th.zeros(4, 1), th.zeros(4, 1))
    batch = batch._replace(returns_to_go=th.tensor([0.0, 2.0, -float("inf"), 5.0]))
    n = model.cql_n_actions
    results, metrics = [], []
    for cql in (plain, model):
        th.manual_seed(0)
        _, q_sampled, logged = cql._q_data_and_sampled(obs, actions, mean, log_std, batch)
        results.append(q_sampled)
        metrics.append(logged)
    raised = results[1] - results[0]
    expected = th.tensor([0.0, 1.0, 0.0, 4.0])  # max(Q, G) - Q with Q = 1
    bounded = slice(n, 3 * n) if next_actions else slice(n, 2 * n)
    th.testing.assert_close(raised[:, bounded], expected.expand_as(raised[:, bounded]))
    assert th.equal(raised[:, :n], th.zeros_like(raised[:, :n]))  # the uniform actions are not bounded
    if not next_actions:  # nor those of pi(.|s')
        assert th.equal(raised[:, 2 * n :], th.zeros_like(raised[:, 2 * n :]))
    assert float(metrics[1]["train/calql_bound_rate"]) == 0.5 and metrics[0] == {}  # CQL's step has no bound


def test_calql_trains_offline_and_online(handmade):
    model = model_on(handmade, CalQL).learn(3)
    model.finetune(StepEnv(), 12)
    assert model._n_updates == 15


def test_an_env_with_other_spaces_is_refused_before_any_step(handmade):
    model = model_on(handmade)
    with pytest.raises(DatasetError, match=r"observation space Box.*differs from the model's Box"):
        model.finetune("InvertedPendulum-v5", 10)
    assert model.num_timesteps == 0 and model.online_buffer is None


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"offline_fraction": 1.5}, ValueError, "offline_fraction"),
        ({"offline_fraction": float("nan")}, ValueError, "offline_fraction"),
        ({"total_timesteps": -1}, ValueError, "total_timesteps"),
        ({"gradient_steps": 0.5}, ValueError, "gradient_steps"),
    ],
)
def test_bad_finetune_arguments_are_refused(handmade, kwargs, error, message):
    model = model_on(handmade)
    with pytest.raises(error, match=message):
        model.finetune(StepEnv(), **{"total_timesteps": 10, **kwargs})
    assert model.num_timesteps == 0 and model.online_buffer is None


def test_a_model_without_its_dataset_needs_offline_fraction_zero(handmade, tmp_path):
    model_on(handmade).save(tmp_path / "model")
    loaded = CQL.load(tmp_path / "model")
    with pytest.raises(DatasetError, match="offline_fraction=0"):
        loaded.finetune(StepEnv(), 5)
    loaded.finetune(StepEnv(), 5, offline_fraction=0.0)
    assert loaded.num_timesteps == 5


def test_online_buffer_samples_with_its_own_generator():
    env = StepEnv()
    buffer = OnlineReplayBuffer(10, env.observation_space, env.action_space, device="cpu", seed=1)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(2)
    obs, _ = env.reset()
    for _ in range(3):
        next_obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        buffer.add(obs, next_obs, np.zeros(1), reward, np.array([terminated]), [{}])
        obs = next_obs
    state = np.random.get_state()
    first = buffer.sample(5).observations
    assert np.array_equal(np.random.get_state()[1], state[1])  # the global NumPy stream is left alone
    assert th.equal(copy.deepcopy(buffer).sample(5).observations, buffer.sample(5).observations)
    assert first.shape == (5, 3)


def test_zoo_fine_tunes_after_the_offline_phase(pendulum_random, tmp_path):
    run_cli(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", CONF["cql"]),
        *("-n", "100", "--eval-freq", "50", "--seed", "0", "--eval-episodes", "1"),
        *("-params", "batch_size:32", "finetune_timesteps:100", "finetune_kwargs:dict(offline_fraction=0.25)"),
        *TINY,
        cwd=tmp_path,
    )
    with np.load(tmp_path / "logs" / "cql" / "Pendulum-v1_1" / "evaluations.npz") as log:
        assert list(log["timesteps"]) == [50, 100, 150, 200]
        assert list(log["phases"]) == ["offline", "offline", "finetune", "finetune"]
        assert int(log["finetune_start"]) == 100 and log["normalized_results"].shape == (4, 1)
    model = CQL.load(tmp_path / "logs" / "cql" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.num_timesteps == 200 and model.offline_fraction == 0.25


def test_the_zoo_maps_log_interval_as_rl_zoo3_does():
    from sb3_bcql.zoo.experiment import log_interval_kwargs

    assert log_interval_kwargs(-1) == {} and log_interval_kwargs(0) == {}
    assert log_interval_kwargs(-2) == {"log_interval": None} and log_interval_kwargs(7) == {"log_interval": 7}


def test_the_logs_say_what_a_timestep_is(handmade, tmp_path):
    import csv

    from stable_baselines3.common.logger import configure

    model = model_on(handmade)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(4, log_interval=2)
    model.finetune(StepEnv(), 10, log_interval=1, progress_bar=True)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    units = [(row["time/timestep_unit"], int(row["time/total_timesteps"])) for row in rows]
    assert units[:2] == [("gradient steps", 2), ("gradient steps", 4)]
    assert [unit for unit, _ in units[2:]] == ["env steps"] * (len(units) - 2) and units[-1][1] == 4 + 10


def own_returns_to_go(buffer: OnlineReplayBuffer, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Each stored row's return-to-go recomputed from the rows of its own episode (the observation names it)."""
    n = buffer.size()
    obs = buffer.observations[:n, 0]
    rewards = buffer.rewards[:n, 0].astype(np.float64)
    expected = np.empty(n)
    for t in range(n):
        same = np.flatnonzero(obs[:, 0] == obs[t, 0])
        later = same[same >= t]
        expected[t] = sum(gamma**k * rewards[row] for k, row in enumerate(later))
    return buffer.returns_to_go[:n, 0], expected


def test_chunked_finetune_closes_a_cut_episode_on_its_own_steps(handmade):
    model = model_on(handmade, gamma=0.5)
    model.finetune(StepEnv(), 12, learning_starts=100)  # episodes 100, 101 and 2 steps of 102
    model.finetune(StepEnv(first_episode=200), 12, learning_starts=100)  # a new env: 102 is cut
    buffer = model.online_buffer
    assert buffer.size() == 24  # the first call's capacity grew: every step kept
    returns, expected = own_returns_to_go(buffer, 0.5)
    closed = np.isfinite(returns)
    assert closed[:12].all()  # episode 102 closed when its env was replaced, on its own two rewards
    np.testing.assert_allclose(returns[closed], expected[closed], rtol=1e-6)
    assert buffer.observations[12, 0, 0] == 200 and buffer.dones[11, 0] == 0  # a cut, not a termination


def test_the_same_env_passed_again_continues_its_episodes(handmade):
    model = model_on(handmade, gamma=0.5)
    env = StepEnv()
    model.finetune(env, 12, learning_starts=100)
    model.finetune(env, 12, learning_starts=100)
    obs = model.online_buffer.observations[:24, 0]
    assert list(obs[10:14, 0]) == [102] * 4 and list(obs[10:14, 1]) == [0, 1, 2, 3]  # not reset between calls
    returns, expected = own_returns_to_go(model.online_buffer, 0.5)  # episodes 100-104, the last ends at step 24
    np.testing.assert_allclose(returns, expected, rtol=1e-6)  # 102's return spans both calls, and only 102's


def test_a_failed_buffer_save_keeps_the_earlier_file(handmade, tmp_path):
    model = model_on(handmade, gamma=0.5)
    model.finetune(StepEnv(), 6, learning_starts=100)
    model.save_replay_buffer(tmp_path / "online")  # SB3's suffix
    saved = (tmp_path / "online.pkl").read_bytes()
    observations, pos, full = model.online_buffer.observations.copy(), model.online_buffer.pos, model.online_buffer.full
    assert pos > 0 or full
    model.online_buffer.unpicklable = lambda: None  # pickling fails midway through the buffer
    with pytest.raises(Exception, match="pickle|lambda"):
        model.save_replay_buffer(tmp_path / "online.pkl")
    assert (tmp_path / "online.pkl").read_bytes() == saved and len(list(tmp_path.iterdir())) == 1
    del model.online_buffer.unpicklable
    model.load_replay_buffer(tmp_path / "online.pkl", truncate_last_traj=False)
    assert (model.online_buffer.pos, model.online_buffer.full) == (pos, full)  # the earlier save, whole
    np.testing.assert_array_equal(model.online_buffer.observations, observations)


def test_a_forced_reset_after_load_closes_the_open_episode(handmade, tmp_path):
    model = model_on(handmade, gamma=0.5)
    model.finetune(StepEnv(), 12, learning_starts=100)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "online.pkl")
    loaded = CQL.load(tmp_path / "model", env=StepEnv(first_episode=300), force_reset=True, dataset=handmade)
    loaded.load_replay_buffer(tmp_path / "online.pkl")
    assert np.all(np.isneginf(loaded.online_buffer.returns_to_go[10:12, 0]))  # open when saved
    loaded.finetune(loaded.env, 3, learning_starts=100)
    returns, expected = own_returns_to_go(loaded.online_buffer, 0.5)
    np.testing.assert_allclose(returns[:12], expected[:12], rtol=1e-6)
    assert loaded.online_buffer.observations[12, 0, 0] == 300


def test_a_given_buffer_size_is_kept_and_writes_over_the_oldest(handmade):
    model = model_on(handmade)
    env = StepEnv()
    model.finetune(env, 8, learning_starts=100, buffer_size=8)
    model.finetune(env, 4, learning_starts=100)
    buffer = model.online_buffer
    assert buffer.buffer_size == 8 and buffer.full and buffer.pos == 4
    assert list(buffer.observations[:4, 0, 0]) == [101, 101, 102, 102]  # steps 9-12 over steps 1-4


def test_the_grown_buffer_keeps_its_rows_in_order_and_its_open_episode():
    env = StepEnv()
    buffer = OnlineReplayBuffer(4, env.observation_space, env.action_space, device="cpu", gamma=0.5, grows=True)
    obs, _ = env.reset()
    for _ in range(6):  # 6 steps into 4 rows: the oldest two written over
        next_obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        buffer.add(obs, next_obs, np.zeros(1), reward, np.array([terminated or truncated]), [{}])
        obs = next_obs if not (terminated or truncated) else env.reset()[0]
    before = buffer.observations[[2, 3, 0, 1], 0].copy()  # oldest first
    buffer.reserve(3)
    assert buffer.buffer_size == 7 and buffer.pos == 4 and not buffer.full
    np.testing.assert_array_equal(buffer.observations[:4, 0], before)
    assert buffer.episode_rows[0] == [2, 3] and buffer.n_open == 2  # the two steps of episode 101 so far
    buffer.close_episodes()
    rewards = buffer.rewards[2:4, 0]
    np.testing.assert_allclose(buffer.returns_to_go[2:4, 0], [rewards[0] + 0.5 * rewards[1], rewards[1]])


def test_calql_trains_on_online_rows_only_once_their_episode_has_closed(handmade, monkeypatch):
    drawn = []
    sample = OnlineReplayBuffer.sample

    def recording(self, batch_size, env=None, closed_only=False):  # type: ignore[no-untyped-def]
        batch = sample(self, batch_size, env, closed_only)
        drawn.append(batch.returns_to_go)
        return batch

    monkeypatch.setattr(OnlineReplayBuffer, "sample", recording)
    calql = model_on(handmade, CalQL)
    calql.finetune(StepEnv(), 12)
    assert calql.wait_for_episode_end and calql._n_updates == 12
    # episode 100 closes at the 4th step: until then the batches are the dataset's rows only
    assert len(drawn) == 12 - 3 and all(th.isfinite(returns).all() for returns in drawn)
    drawn.clear()
    plain = model_on(handmade, CalQL)
    plain.finetune(StepEnv(), 12, wait_for_episode_end=False)  # open episodes' rows drawn, without a bound
    assert len(drawn) == 12 and any(th.isneginf(returns).any() for returns in drawn)
    assert not model_on(handmade).finetune(StepEnv(), 2).wait_for_episode_end  # plain CQL needs no bound


def test_a_new_env_in_a_later_call_does_not_repeat_the_first_episode(handmade):
    model = model_on(handmade)
    model.finetune(gym.make("Pendulum-v1"), 5, learning_starts=100)
    model.finetune(gym.make("Pendulum-v1"), 5, learning_starts=100)
    first, later = model.online_buffer.observations[0, 0], model.online_buffer.observations[5, 0]
    assert not np.allclose(first, later)  # reseeded with the model's seed plus the timestep count
    again = model_on(handmade)
    again.finetune(gym.make("Pendulum-v1"), 5, learning_starts=100)
    np.testing.assert_array_equal(again.online_buffer.observations[0, 0], first)  # the first call: the model's seed
    again.finetune(gym.make("Pendulum-v1"), 5, learning_starts=100, seed=model.seed)  # reseeded when asked
    np.testing.assert_array_equal(again.online_buffer.observations[5, 0], first)
