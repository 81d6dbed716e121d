"""CQL: the loss against independent computations, SAC equivalence, determinism, save/load, learning."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from host_syncs import HostSyncs
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger
from torch.distributions import Normal

from sb3_bcql import CQL, NonFiniteLossError
from sb3_bcql.common.finite_checks import DEVICE_CHECK_FREQ
from sb3_bcql.cql.policies import UncheckedSquashedDiagGaussian

TINY = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, cql_n_actions=3, seed=0)


def flat(module):
    return th.cat([p.detach().flatten() for p in module.parameters()])


def test_conservative_term_matches_straightforward_computation(pendulum_random):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY)
    batch = model.replay_buffer.sample(6)
    obs, actions, next_obs = batch.observations, batch.actions, batch.next_observations
    n, b, a_dim = model.cql_n_actions, len(obs), actions.shape[1]
    with th.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(th.cat([obs, next_obs]))
        th.manual_seed(5)
        q_data, q_sampled, _ = model._q_data_and_sampled(obs, actions, mean, log_std)
        gap = (th.logsumexp(q_sampled, dim=1) - q_data).mean(dim=1)

        th.manual_seed(5)  # the same draws, in the same order: uniform, then Gaussian noise
        uniform = th.empty((n, b, a_dim)).uniform_(-1.0, 1.0)
        noise = th.randn((n, 2 * b, a_dim))
        expected = []
        for q_net in model.critic.q_networks:

            def q(state, action, q_net=q_net):
                return q_net(th.cat([state, action]).unsqueeze(0)).item()

            gaps = []
            for k in range(b):
                values = [q(obs[k], uniform[j, k]) - a_dim * math.log(0.5) for j in range(n)]
                for offset in (0, b):  # pi(.|s), then pi(.|s') -- both evaluated at s
                    dist = Normal(mean[offset + k], log_std[offset + k].exp())
                    for j in range(n):
                        pre_tanh = mean[offset + k] + log_std[offset + k].exp() * noise[j, offset + k]
                        action = th.tanh(pre_tanh)
                        log_p = dist.log_prob(pre_tanh).sum() - th.log(1 - action**2 + 1e-6).sum()
                        values.append(q(obs[k], action) - log_p.item())
                m = max(values)
                logsumexp = m + math.log(sum(math.exp(v - m) for v in values))
                gaps.append(logsumexp - q(obs[k], actions[k]))
            expected.append(np.mean(gaps))
    np.testing.assert_allclose(gap.numpy(), expected, rtol=1e-4, atol=1e-4)


def test_alpha_zero_with_entropy_backup_matches_sac(pendulum_random):
    kwargs = dict(policy_kwargs=dict(net_arch=[32, 32]), batch_size=32, learning_rate=3e-4, seed=0)
    cql = CQL(
        "MlpPolicy",
        "Pendulum-v1",
        dataset=pendulum_random,
        cql_alpha=0.0,
        backup_entropy=True,
        normalize_observations=False,
        actor_learning_rate=None,
        **kwargs,
    )
    sac = SAC("MlpPolicy", "Pendulum-v1", learning_starts=0, **kwargs)
    sac.set_logger(Logger(folder=None, output_formats=[]))
    cql.set_logger(Logger(folder=None, output_formats=[]))
    missing, unexpected = sac.policy.load_state_dict(cql.policy.state_dict(), strict=False)
    assert not missing and all(k.startswith("obs_normalizer") for k in unexpected)
    batch = cql.replay_buffer.sample(32)
    cql.replay_buffer.sample = lambda *_args, **_kw: batch
    sac.replay_buffer.sample = lambda *_args, **_kw: batch
    before = flat(cql.critic)
    th.manual_seed(123)
    sac.train(gradient_steps=1, batch_size=32)
    th.manual_seed(123)
    cql.train(gradient_steps=1, batch_size=32)
    step = (flat(sac.critic) - before).abs().max().item()
    assert step > 1e-4  # the update did move the critic (Adam's first step is ~lr = 3e-4)
    # SAC halves its critic loss. Adam's first step is scale-free except where |grad| ~ eps = 1e-8:
    # measured over 5 seeds, at most 0.16% of critic weights differ by more than 1e-6, the worst by
    # 3.4e-5 (a tenth of a step). The actor, which sees the updated critic in both, matches to 1e-8.
    for ours, theirs in ((cql.critic, sac.critic), (cql.critic_target, sac.critic_target)):
        diff = (flat(ours) - flat(theirs)).abs()
        assert (diff > 1e-6).float().mean().item() < 0.005
        assert diff.max().item() < 1e-4
    np.testing.assert_allclose(flat(cql.actor).numpy(), flat(sac.actor).numpy(), atol=1e-6, rtol=0)
    assert cql.log_ent_coef.item() == pytest.approx(sac.log_ent_coef.item(), abs=1e-6)


def test_fixed_seed_is_deterministic(pendulum_random):
    def run():
        return flat(CQL("MlpPolicy", None, dataset=pendulum_random, **TINY).learn(25).policy)

    first, second = run(), run()
    assert th.equal(first, second)
    other = flat(CQL("MlpPolicy", None, dataset=pendulum_random, **{**TINY, "seed": 1}).learn(25).policy)
    assert not th.equal(first, other)


@pytest.mark.parametrize("options", [{}, {"cql_lagrange": True, "ent_coef": 0.1}])
def test_save_load_continues_identically(pendulum_random, tmp_path, options):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY, **options).learn(20)
    model.save(tmp_path / "m")
    # continue the original first: building a model reseeds torch's global RNG, as in SB3
    optimizer_steps = float(model.actor.optimizer.state_dict()["state"][0]["step"])
    model.learn(15, reset_num_timesteps=False)
    loaded = CQL.load(tmp_path / "m", dataset=pendulum_random)
    assert loaded.actor.optimizer.state_dict()["state"][0]["step"] == optimizer_steps == 20
    for name in ("log_cql_alpha", "log_ent_coef", "ent_coef_tensor"):
        if getattr(model, name, None) is not None:
            assert getattr(loaded, name) is not None, name
    loaded.learn(15, reset_num_timesteps=False)
    assert loaded.num_timesteps == 35
    assert th.equal(flat(model.policy), flat(loaded.policy))


def test_non_finite_loss_stops_before_the_update(pendulum_random):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY)
    model.learn(3)
    model.replay_buffer.rewards[:] = float("nan")
    critic_before = flat(model.critic)
    with pytest.raises(NonFiniteLossError, match=r"critic_loss at gradient step 4"):
        model.learn(5, reset_num_timesteps=False)
    assert th.equal(flat(model.critic), critic_before)


@pytest.mark.parametrize("raised_at", ["the next check", "the end of learn"])
def test_guard_skips_updates_between_checks_without_a_sync(pendulum_random, raised_at):
    # checked steps: 1, 6, 11, ... (freq 5) or 1, 11, ... (freq 10); NaN rewards from step 4 on
    freq, more_steps = (5, 10) if raised_at == "the next check" else (10, 2)
    model = CQL("MlpPolicy", None, dataset=pendulum_random, finite_check_freq=freq, cql_lagrange=True, **TINY)
    assert all(
        opt.found_inf is model.finite_checks.guard.skip for opt in (model.critic.optimizer, model.cql_alpha_optimizer)
    )
    model.learn(3)
    state = [
        flat(model.critic),
        flat(model.actor),
        model.log_ent_coef.detach().clone(),
        model.log_cql_alpha.detach().clone(),
    ]
    model.replay_buffer.rewards[:] = float("nan")
    with pytest.raises(
        NonFiniteLossError, match=r"critic_loss at gradient step 4; the updates from that step on \(to step 5\)"
    ):
        model.learn(more_steps, reset_num_timesteps=False)
    assert model.num_timesteps == 5  # raised in step 6's check, or after step 5, the last of learn()
    after = [flat(model.critic), flat(model.actor), model.log_ent_coef.detach(), model.log_cql_alpha.detach()]
    for before, now in zip(state, after, strict=True):
        assert th.equal(before, now)  # steps 4 and 5 were skipped on the device
    assert float(model.critic.optimizer.state_dict()["state"][0]["step"]) == 3
    assert th.isfinite(flat(model.critic_target)).all()


@pytest.mark.parametrize(
    "options",
    [{}, {"use_bf16": True}, {"critic_block_rows": 0}, {"cql_lagrange": True, "cql_max_target_backup": True}],
)
def test_gradient_steps_read_nothing_back_between_checks(pendulum_random, options):
    # on a GPU each read-back waits for the device; the steps between finite checks must make none
    model = CQL("MlpPolicy", None, dataset=pendulum_random, finite_check_freq=4, backup_entropy=True, **TINY, **options)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.train(1, 16)  # step 1: checked
    with HostSyncs() as unchecked:
        model.train(3, 16)  # steps 2-4
    assert unchecked.calls == []
    with HostSyncs() as checked:
        model.train(1, 16)  # step 5, checked: the device guard's flag, the critic stage's losses, the actor's
    assert len(checked.calls) == 3 and all(call.startswith("__bool__ at") for call in checked.calls)
    # without the override, torch.distributions validates the actor's Gaussian with bool() every step
    assert isinstance(model.actor.action_dist, UncheckedSquashedDiagGaussian)


def test_finite_check_freq_default_depends_on_the_device(pendulum_random):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY)
    assert model.finite_check_freq is None and model.finite_checks.every == 1  # CPU: a check costs nothing
    model.device = th.device("meta")  # what _setup_finite_check would see on a GPU
    model._setup_finite_check([model.critic.optimizer, model.actor.optimizer])
    assert model.finite_checks.every == DEVICE_CHECK_FREQ
    unfused = dict(TINY, policy_kwargs=dict(net_arch=[16, 16], optimizer_kwargs=dict(foreach=False)))
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **unfused)
    model.device = th.device("meta")
    model._setup_finite_check([model.critic.optimizer, model.actor.optimizer])
    assert model.finite_checks.every == 1  # unguarded between checks: every step stays checked
    assert CQL("MlpPolicy", None, dataset=pendulum_random, finite_check_freq=7, **TINY).finite_checks.every == 7


def test_no_device_guard_for_unfused_optimizers(pendulum_random):
    kwargs = dict(TINY, policy_kwargs=dict(net_arch=[16, 16], optimizer_kwargs=dict(foreach=False)))
    model = CQL("MlpPolicy", None, dataset=pendulum_random, finite_check_freq=5, **kwargs)
    assert model.finite_checks.guard is None and not hasattr(model.critic.optimizer, "found_inf")
    assert CQL("MlpPolicy", None, dataset=pendulum_random, finite_check_freq=0, **TINY).finite_checks.guard is None


def test_lagrange_and_max_backup_log_their_terms(pendulum_random, tmp_path):
    from stable_baselines3.common.logger import configure

    model = CQL("MlpPolicy", None, dataset=pendulum_random, cql_lagrange=True, cql_max_target_backup=True, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(10, log_interval=10)
    text = (tmp_path / "progress.csv").read_text()
    for key in ("train/cql_alpha_loss", "train/cql_alpha", "train/cql_action_gap", "train/q_sampled_logsumexp"):
        assert key in text
    assert model.log_cql_alpha.item() != 0.0  # the multiplier moved


def test_gap_clipping_bounds_the_logged_gap(pendulum_random):
    """CORL's ``cql_clip_diff_min/max``: each state's gap is clipped before its mean, so the mean lies inside."""
    free = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY)
    clipped = CQL("MlpPolicy", None, dataset=pendulum_random, cql_clip_diff_min=-0.5, cql_clip_diff_max=0.25, **TINY)
    train_on_one_batch(free, clipped, steps=3)
    free_gap, clipped_gap = (
        float(m._metric_sums["train/cql_action_gap"]) / m._metric_counts["train/cql_action_gap"]
        for m in (free, clipped)
    )
    assert free_gap > 1.0  # 30 sampled actions' logsumexp lies well above the data action's Q
    assert -0.5 <= clipped_gap <= 0.25


def test_temperature_learning_rate_is_its_own(pendulum_random, tmp_path):
    model = CQL("MlpPolicy", None, dataset=pendulum_random, ent_coef_learning_rate=1e-5, **TINY).learn(3)
    assert model.ent_coef_optimizer.param_groups[0]["lr"] == 1e-5
    assert model.critic.optimizer.param_groups[0]["lr"] == 3e-4
    model.save(tmp_path / "model.zip")
    loaded = CQL.load(tmp_path / "model.zip", dataset=pendulum_random).learn(2, reset_num_timesteps=False)
    assert loaded.ent_coef_optimizer.param_groups[0]["lr"] == 1e-5
    default = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY).learn(1)
    assert default.ent_coef_optimizer.param_groups[0]["lr"] == 3e-4  # SB3's SAC: the critics' rate


def train_on_one_batch(*models, steps: int, batch_size: int = 16):
    """``steps`` gradient steps of each model, all on the first model's one batch, from the same torch seed."""
    batch = models[0].replay_buffer.sample(batch_size)
    for model in models:
        model.replay_buffer.sample = lambda *_a, **_k: batch
        model.set_logger(Logger(folder=None, output_formats=[]))
        th.manual_seed(0)
        model.train(steps, batch_size)


def test_net_arch_and_critics_from_policy_kwargs(pendulum_random):
    model = CQL(
        "MlpPolicy",
        None,
        dataset=pendulum_random,
        policy_kwargs=dict(net_arch=dict(pi=[8], qf=[12, 12]), n_critics=3),
        batch_size=8,
    ).learn(2)
    assert len(model.critic.q_networks) == 3
    assert model.actor.latent_pi[0].out_features == 8
    assert model.critic.q_networks[0][0].out_features == 12


def test_env_spaces_dtype_kept(pendulum_random):
    model = CQL("MlpPolicy", gym.make("Pendulum-v1"), dataset=pendulum_random, **TINY)
    assert model.observation_space.dtype == gym.make("Pendulum-v1").observation_space.dtype
    assert model.replay_buffer.observations.dtype == th.float32


def test_fused_adam_is_the_default_and_matches_sb3_adam(pendulum_random):
    def model(**optimizer_kwargs):
        kwargs = dict(TINY, policy_kwargs=dict(net_arch=[16, 16], optimizer_kwargs=optimizer_kwargs))
        return CQL("MlpPolicy", None, dataset=pendulum_random, cql_lagrange=True, **kwargs)

    fused = model()
    optimizers = (fused.actor.optimizer, fused.critic.optimizer, fused.ent_coef_optimizer, fused.cql_alpha_optimizer)
    assert all(opt.defaults["fused"] for opt in optimizers)
    start = flat(fused.policy)
    fused = flat(fused.learn(10).policy)
    plain = model(foreach=False)  # SB3's default: PyTorch's single-tensor Adam on CPU
    assert plain.critic.optimizer.defaults["foreach"] is False and not plain.critic.optimizer.defaults["fused"]
    plain = flat(plain.learn(10).policy)
    assert (plain - start).abs().max().item() > 1e-3
    assert (fused - plain).abs().max().item() < 1e-6  # measured: bit-identical over seeds 0-2
    rms = dict(TINY, policy_kwargs=dict(optimizer_class=th.optim.RMSprop))
    rms = CQL("MlpPolicy", None, dataset=pendulum_random, **rms)
    assert isinstance(rms.critic.optimizer, th.optim.RMSprop) and "fused" not in rms.policy.optimizer_kwargs
