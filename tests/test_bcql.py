"""BCQL: the generator of Eq. 4, the boundary term of Eq. 6, the reference policy forms, save/load."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
import torch as th
from host_syncs import HostSyncs
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_bcql import BCQL, CQL, BoundaryStateGenerator, GaussianNoiseGenerator

matplotlib.use("Agg")

NETS = dict(policy_kwargs=dict(net_arch=[32, 32]), batch_size=64, cql_n_actions=2)
QUICK = dict(reference_policy="bc", reference_steps=50, generator_steps=50, generator_kwargs=dict(net_arch=[32, 32]))


def flat(module):
    return th.cat([p.detach().flatten() for p in module.parameters()])


@pytest.fixture(scope="module")
def uncertain_reference(pendulum_random):
    """A reference whose log-std grows with the (normalised) angular velocity obs[2]:
    its entropy depends on the state, so there is something for the generator to find."""
    ref = CQL("MlpPolicy", None, dataset=pendulum_random, seed=0, **NETS)
    with th.no_grad():
        first, second = ref.actor.latent_pi[0], ref.actor.latent_pi[2]
        for layer in (first, second, ref.actor.log_std):
            layer.weight.zero_()
            layer.bias.zero_()
        first.weight[0, 2] = 1.0
        second.weight[0, 0] = 1.0
        ref.actor.log_std.weight[0, 0] = 1.0
        ref.actor.log_std.bias.fill_(-1.0)
    return ref


def fitted(dataset, reference, beta, seed=0):
    model = BCQL(
        "MlpPolicy", None, dataset=dataset, reference_policy=reference, generator_steps=600, seed=seed,
        generator_kwargs=dict(entropy_weight=beta, learning_rate=1e-3, net_arch=[64, 64]), **NETS,
    )  # fmt: skip
    model.learn(0)  # Algorithm 1, line 1 only
    return model


def test_generator_raises_reference_entropy_and_beta_sets_the_distance(pendulum_random, uncertain_reference):
    """Measured (seeds 0-4, 600 generator steps): the reference's entropy is 0.37 on data states and
    0.47-0.66 on states generated with beta_G=5 (0.66 for seed 0); the KL to the data is 0.07-2.8 at beta_G=5
    against 0.008-0.044 at beta_G=0.2 (4.6x at the least, seed 3), and the states move 0.35-1.33 std against
    0.13-0.26: paper Table 2's direction. With 300 steps, 2 of 5 seeds at beta_G=5 went so far that the
    squashed (tanh) entropy fell again, so the test trains 600 steps and keeps margins below the worst seed."""
    diagnostics = {
        beta: fitted(pendulum_random, uncertain_reference, beta).boundary_diagnostics(1024) for beta in (0.2, 5.0)
    }
    strong, weak = diagnostics[5.0], diagnostics[0.2]
    assert strong["ref_entropy_generated"] > strong["ref_entropy_data"] + 0.1
    assert strong["kl"] > 3 * weak["kl"]
    assert strong["mean_distance"] > weak["mean_distance"]
    assert set(strong) >= {"kl", "ref_entropy_generated", "ref_entropy_data", "policy_entropy_generated",
                           "policy_entropy_data", "discriminator_accuracy"}  # fmt: skip


def test_generator_trains_on_fused_adam_as_on_plain_adam():
    states = th.randn(512, 3, generator=th.Generator().manual_seed(0))

    def reference(s):  # an entropy that grows with |s_0|
        return th.zeros(s.shape[0], 2), s[:, :1].abs().expand(-1, 2) - 1.0

    def trained(fused):
        th.manual_seed(0)
        generator = BoundaryStateGenerator(3, net_arch=[16, 16], learning_rate=1e-3, seed=0)
        assert generator.generator_optimizer.defaults["fused"] and generator.discriminator_optimizer.defaults["fused"]
        if not fused:
            generator.generator_optimizer = th.optim.Adam(generator.generator.parameters(), lr=1e-3)
            generator.discriminator_optimizer = th.optim.Adam(generator.discriminator.parameters(), lr=1e-3)
        start = flat(generator)
        generator.fit(states, reference, n_steps=30, batch_size=64)
        return start, flat(generator)

    (start, fused), (_, plain) = trained(True), trained(False)
    assert (fused - start).abs().max() > 1e-3  # it trained (measured: 0.030-0.032, seeds 0-2)
    assert (fused - plain).abs().max().item() < 1e-6  # measured: 1.5e-8 to 3.0e-8, float rounding


def test_boundary_weight_zero_is_cql_exactly(pendulum_random):
    cql = CQL("MlpPolicy", None, dataset=pendulum_random, seed=3, **NETS).learn(30)
    bcql = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=3, boundary_weight=0.0, **QUICK, **NETS).learn(30)
    assert bcql.generator.fitted and bcql.reference_network is not None
    assert th.equal(flat(cql.actor), flat(bcql.actor))
    assert th.equal(flat(cql.critic), flat(bcql.critic))


def test_boundary_term_changes_the_actor_only_through_its_loss(pendulum_random):
    cql = CQL("MlpPolicy", None, dataset=pendulum_random, seed=3, **NETS).learn(10)
    bcql = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=3, boundary_weight=1.0, **QUICK, **NETS).learn(10)
    assert not th.equal(flat(cql.actor), flat(bcql.actor))
    assert "train/boundary_entropy" in bcql._metric_sums


def test_boundary_term_reads_nothing_back_to_the_host(pendulum_random):
    model = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=0, finite_check_freq=0, **QUICK, **NETS)
    model.fit_boundary_generator()
    model.set_logger(Logger(folder=None, output_formats=[]))
    with HostSyncs() as syncs:
        model.train(3, 64)
    assert syncs.calls == []
    assert "train/boundary_entropy" in model._metric_sums  # the boundary term ran


def test_fit_before_learn(pendulum_random):
    model = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=0, **QUICK, **NETS)
    model.fit_boundary_generator()
    assert bool(model.generator.fitted) and model.reference_network is not None
    assert model.boundary_diagnostics(64)["kl"] >= 0.0


def test_public_surface(pendulum_random):
    model = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=0, **QUICK, **NETS).learn(5)
    origin = model.replay_buffer.sample(10).observations
    boundary = model.generator.sample(origin)
    assert boundary.shape == origin.shape and boundary.device == origin.device and not boundary.requires_grad
    assert not th.equal(boundary, origin)
    actions, log_prob = model.reference_network.actor.action_log_prob(origin)
    assert actions.shape == (10, 1) and log_prob.shape == (10,)
    from sb3_bcql.bcql import plot_boundary_states

    ax = plot_boundary_states(model, n_states=200)
    assert len(ax.collections) == 2


def test_save_load_restores_generator_and_reference_and_continues(pendulum_random, tmp_path):
    model = BCQL("MlpPolicy", None, dataset=pendulum_random, seed=0, **QUICK, **NETS).learn(10)
    model.save(tmp_path / "bcql")
    model.learn(8, reset_num_timesteps=False)
    loaded = BCQL.load(tmp_path / "bcql", dataset=pendulum_random)
    assert bool(loaded.generator.fitted)
    assert th.equal(flat(loaded.reference_network), flat(BCQL.load(tmp_path / "bcql").reference_network))
    loaded.learn(8, reset_num_timesteps=False)
    assert th.equal(flat(model.policy), flat(loaded.policy))
    assert th.equal(flat(model.generator), flat(loaded.generator))
    assert th.equal(flat(model.reference_network), flat(loaded.reference_network))


@pytest.mark.parametrize("form", ["model", "path", "bc", "cql"])
def test_every_reference_form(pendulum_random, tmp_path, form):
    trained = CQL("MlpPolicy", None, dataset=pendulum_random, seed=1, **NETS).learn(5)
    trained.save(tmp_path / "ref")
    spec = {"model": trained, "path": str(tmp_path / "ref.zip"), "bc": "bc", "cql": "cql"}[form]
    model = BCQL(
        "MlpPolicy", None, dataset=pendulum_random, reference_policy=spec, reference_steps=20, generator_steps=5,
        generator_kwargs=dict(net_arch=[16]), seed=0, **NETS,
    ).learn(3)  # fmt: skip
    obs = model.replay_buffer.sample(4).observations
    if form in ("model", "path"):  # the given reference's weights, unchanged
        with th.no_grad():
            theirs = trained.actor(obs, deterministic=True)
            ours = model.reference_network.actor(obs, deterministic=True)
        np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-5, atol=1e-6)
    assert all(not p.requires_grad for p in model.reference_network.parameters())
    # the reference's temperature where it has one: a given model's (or file's) as it is, a CQL's trained here
    ent_coef = model.boundary_diagnostics(32).get("ref_ent_coef")
    if form in ("model", "path"):
        assert ent_coef == pytest.approx(float(trained.log_ent_coef.exp()))
    elif form == "cql":
        assert 0.0 < ent_coef < 1.0
    else:
        assert ent_coef is None  # a behaviour-cloned actor has no temperature


class RecordingWriter(KVWriter):
    """Keeps the keys of every dump."""

    def __init__(self):
        self.dumps: list[set[str]] = []

    def write(self, key_values, key_excluded, step=0):
        self.dumps.append(set(key_values))

    def close(self):
        pass


def test_cql_reference_logs_under_its_own_prefix(pendulum_random):
    writer = RecordingWriter()
    model = BCQL(
        "MlpPolicy", None, dataset=pendulum_random, reference_policy="cql", reference_steps=1000, generator_steps=5,
        generator_kwargs=dict(net_arch=[16]), seed=0, **NETS,
    )  # fmt: skip
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(10, log_interval=10)
    # dumps: the reference's (at its step 1000), the generator's (step 5), BCQL's own (step 10)
    reference_dump, generator_dump, own_dump = writer.dumps
    assert "reference/train/critic_loss" in reference_dump
    assert not any(key.startswith("train/") for key in reference_dump)
    assert all(key.startswith("generator/") for key in generator_dump)
    # what shows a collapse along the fit: the distance of the boundary states and their KL to the data
    assert {"generator/mean_distance", "generator/kl", "generator/discriminator_accuracy"} <= generator_dump
    assert "train/critic_loss" in own_dump and not any(key.startswith("reference/train/") for key in own_dump)
    # the reference CQL's temperature, learned from 1.0 over its 1000 steps, is reported with the diagnostics
    assert 0.0 < model.boundary_diagnostics(64)["ref_ent_coef"] < 1.0


#: a value other than CQL's default for every CQL setting (``reference.cql_setting_names()``) and speed option
NON_DEFAULT_CQL = dict(
    learning_rate=2e-4, actor_learning_rate=3e-5, batch_size=32, tau=0.01, gamma=0.95, ent_coef=0.2,
    target_update_interval=2, target_entropy=-0.5, cql_alpha=2.0, cql_n_actions=3, cql_temperature=0.5,
    cql_lagrange=True, cql_target_action_gap=3.0, cql_max_target_backup=True,
    finetune_cql_alpha=1.0, backup_entropy=True, ent_coef_learning_rate=1e-4, cql_clip_diff_min=-100.0,
    cql_clip_diff_max=100.0,
    normalize_observations=False, reward_scale=0.5, reward_bias=0.1, clip_actions=True, finite_check_freq=3,
    policy_kwargs=dict(net_arch=[16, 16], n_critics=3),
    use_bf16=True, compile=True, compile_mode="reduce-overhead", critic_block_rows=64,
)  # fmt: skip


def test_cql_reference_takes_every_cql_setting_of_the_model(pendulum_random, monkeypatch):
    import inspect

    from sb3_bcql.accel import SpeedOptions
    from sb3_bcql.accel.blocked_critic import BlockedQValues
    from sb3_bcql.bcql import reference

    # the table covers every setting of CQL's signature and every speed option, each away from its default
    defaults = {name: p.default for name, p in inspect.signature(CQL.__init__).parameters.items()}
    defaults.update(SpeedOptions().as_kwargs())
    assert set(NON_DEFAULT_CQL) == set(reference.cql_setting_names()) | set(SpeedOptions().as_kwargs())
    assert all(NON_DEFAULT_CQL[name] != defaults[name] for name in NON_DEFAULT_CQL)

    made, learn = [], CQL.learn

    def recording_learn(self, *args, **kwargs):
        made.append(self)
        return learn(self, *args, **kwargs)

    monkeypatch.setattr(CQL, "learn", recording_learn)  # the reference CQL learns; BCQL here does not
    model = BCQL(
        "MlpPolicy", None, dataset=pendulum_random, reference_policy="cql", reference_steps=2, generator_steps=2,
        generator_kwargs=dict(net_arch=[16]), reference_kwargs=dict(cql_temperature=0.25), seed=0,
        **NON_DEFAULT_CQL,
    )  # fmt: skip
    model.fit_boundary_generator()
    (ref,) = made
    got = {name: getattr(ref, name) for name in reference.cql_setting_names()}
    got.update(ref.speed_options.as_kwargs())
    assert got == {**NON_DEFAULT_CQL, "cql_temperature": 0.25}  # reference_kwargs override the model's
    assert ref.seed == 1 and ref.num_timesteps == 2 and len(ref.critic.q_networks) == 3
    assert isinstance(ref.forwards.many_actions_q, BlockedQValues) and ref.forwards.many_actions_q.block_rows == 64


def test_gaussian_noise_generator_is_pluggable(pendulum_random):
    model = BCQL(
        "MlpPolicy", None, dataset=pendulum_random, generator_class=GaussianNoiseGenerator,
        generator_kwargs=dict(scale=0.5), reference_policy="bc", reference_steps=10, seed=0, **NETS,
    ).learn(5)  # fmt: skip
    origin = model.replay_buffer.sample(2000).observations
    noise = model.generator.sample(origin) - origin
    assert noise.std().item() == pytest.approx(0.5, rel=0.1)


def test_bad_values(pendulum_random, tmp_path, minari_root):
    with pytest.raises(ValueError, match="boundary_weight"):
        BCQL("MlpPolicy", None, dataset=pendulum_random, boundary_weight=-1.0)
    with pytest.raises(ValueError, match="entropy_weight"):
        BCQL("MlpPolicy", None, dataset=pendulum_random, generator_kwargs=dict(entropy_weight=-0.5))
    with pytest.raises(FileNotFoundError, match="no file at"):
        BCQL("MlpPolicy", None, dataset=pendulum_random, reference_policy=str(tmp_path / "missing.zip"))
    from sb3_bcql.datasets import build_datasets

    other = build_datasets("InvertedPendulum-v5", ["random"], n_steps=200, namespace="other", progress=False)["random"]
    wrong = CQL("MlpPolicy", None, dataset=other, **NETS)
    with pytest.raises(ValueError, match="observation space .* differs"):
        BCQL("MlpPolicy", None, dataset=pendulum_random, reference_policy=wrong)


@pytest.mark.parametrize("estimator", ["spread", "squashed"])
def test_the_spread_estimators_move_the_spread_and_never_the_mean(estimator):
    from sb3_bcql.bcql.generators import policy_entropy

    mean = th.tensor([[0.8, -1.5]], requires_grad=True)
    log_std = th.tensor([[-0.5, 0.3]], requires_grad=True)
    th.manual_seed(0)
    spread = policy_entropy(mean, log_std, n_samples=200_000, estimator=estimator).sum()
    th.manual_seed(0)
    sampled = policy_entropy(mean, log_std, n_samples=200_000, estimator="sampled").sum()
    assert spread.item() == pytest.approx(sampled.item(), abs=0.01)  # the same quantity ...
    grad_mean, grad_std = th.autograd.grad(spread, (mean, log_std), allow_unused=True, materialize_grads=True)
    assert th.equal(grad_mean, th.zeros_like(mean)) and (grad_std.abs() > 1e-3).all()  # ... through the spread only
    grad_mean, _ = th.autograd.grad(sampled, (mean, log_std))
    assert (grad_mean.abs() > 1e-3).all()  # the plain estimate moves the mean too


def test_the_squashed_estimate_is_the_squashed_entropy():
    from scipy import integrate

    from sb3_bcql.bcql.generators import squashed_entropy

    def by_integration(mu, log_std):  # H[tanh(u)] = H[u] + E[log(1 - tanh(u)^2)], numerically
        sd = np.exp(log_std)
        density = lambda u: np.exp(-0.5 * ((u - mu) / sd) ** 2) / (sd * np.sqrt(2 * np.pi))  # noqa: E731
        log_sech2 = lambda u: -2.0 * (np.logaddexp(u, -u) - np.log(2.0))  # log(1 - tanh(u)^2), stable  # noqa: E731
        jacobian = integrate.quad(lambda u: density(u) * log_sech2(u), mu - 12 * sd, mu + 12 * sd, points=[0.0])[0]
        return log_std + 0.5 * (1 + np.log(2 * np.pi)) + jacobian

    for mu, log_std in [(0.0, -2.0), (0.0, 0.0), (1.3, -0.4), (-2.5, 0.7), (3.0, 1.0)]:
        value = squashed_entropy(th.tensor([[mu]], dtype=th.float64), th.tensor([[log_std]], dtype=th.float64))
        assert float(value) == pytest.approx(by_integration(mu, log_std), abs=2e-3)
    wide = squashed_entropy(th.tensor([[0.0]], dtype=th.float64), th.tensor([[2.0]], dtype=th.float64))
    assert float(wide) == pytest.approx(by_integration(0.0, 2.0), abs=0.1)  # at SB3's clamp, far past the peak


@pytest.mark.parametrize("estimator", ["spread", "squashed"])
def test_the_spread_estimates_rise_then_fall_below_the_uniforms_entropy(estimator):
    from sb3_bcql.bcql.generators import policy_entropy

    th.manual_seed(0)
    log_stds = th.linspace(-2.0, 2.0, 9)
    for mean in (0.0, 1.5):
        values = [
            float(policy_entropy(th.full((1, 2), mean), th.full((1, 2), float(s)), 20_000, estimator=estimator))
            for s in log_stds
        ]
        peak = int(np.argmax(values))
        assert 0 < peak < len(values) - 1  # bounded: a spread past the tanh's range lowers it
        assert max(values) <= 2 * np.log(2.0) + 0.02  # the uniform on [-1, 1]^2 has the largest entropy there
        assert values[-1] < values[peak] - 0.6 and np.all(np.diff(values[peak:]) < 0)  # it stops, then falls
    gaussian = [
        float(policy_entropy(th.zeros(1, 1), th.full((1, 1), float(s)), estimator="gaussian")) for s in log_stds
    ]
    assert np.all(np.diff(gaussian) > 0)  # the pre-tanh entropy keeps rising: the unbounded one


def test_raising_the_squashed_estimate_stops_short_of_the_clamp():
    """Gradient ascent on each estimator from a narrow policy: the pre-tanh entropy drives the log std to SB3's
    clamp (2), the squashed one stops at the spread of the largest squashed entropy, far inside it."""
    from sb3_bcql.bcql.generators import policy_entropy

    final = {}
    for estimator in ("squashed", "gaussian"):
        log_std = th.full((1, 1), -2.0, requires_grad=True)
        optimizer = th.optim.Adam([log_std], lr=0.05)
        for _ in range(400):
            loss = -policy_entropy(th.zeros(1, 1), log_std.clamp(-20, 2), estimator=estimator).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        final[estimator] = float(log_std.detach().clamp(-20, 2))
    assert final["gaussian"] == pytest.approx(2.0)
    assert -0.5 < final["squashed"] < 0.5  # the peak of the squashed entropy at mean 0: log std about 0


def test_the_squashed_boundary_term_leaves_the_policys_actions_where_cql_puts_them(pendulum_random):
    """On a small trained model the sampled term pulls the actions at data states toward 0; the squashed one, whose
    gradient reaches the policy only through its spread, leaves them near lambda = 0's (CQL's, same seed).
    Measured (seed 0, 300 steps, lambda 1): mean |action| CQL 0.086, sampled 0.051, squashed 0.085; mean distance
    from CQL's actions 0.043 and 0.002."""
    rows = np.concatenate([episode.observations[:-1] for episode in pendulum_random.iterate_episodes()])[:500]

    def actions(model):
        model.learn(300)
        return model.policy.scale_action(model.predict(rows, deterministic=True)[0])

    cql = actions(CQL("MlpPolicy", None, dataset=pendulum_random, seed=0, **NETS))
    moved = {}
    for estimator in ("sampled", "squashed"):
        model = BCQL(
            "MlpPolicy", None, dataset=pendulum_random, seed=0, boundary_entropy_estimator=estimator, **QUICK, **NETS
        )
        moved[estimator] = actions(model)
    assert np.abs(moved["sampled"]).mean() < 0.8 * np.abs(cql).mean()  # the sampled term shrinks the actions
    distance = {estimator: np.abs(a - cql).mean() for estimator, a in moved.items()}
    assert distance["squashed"] < distance["sampled"] / 4


def test_the_matched_gap_is_zero_above_the_reference_and_reaches_mean_and_spread_below():
    from sb3_bcql.bcql.generators import matched_entropy_gap, squashed_entropy

    mean = th.tensor([[0.8, -1.5], [0.1, 0.2]], requires_grad=True)
    log_std = th.tensor([[-0.5, 0.3], [-2.0, -1.5]], requires_grad=True)
    own = squashed_entropy(mean, log_std).detach()
    reference = th.stack([own[0] - 0.5, own[1] + 0.5])  # the first state above the reference, the second below
    for margin in (0.0, 0.3):
        gap, entropy = matched_entropy_gap(mean, log_std, reference, margin)
        assert th.allclose(entropy, own)
        assert gap[0].item() == 0.0 and gap[1].item() == pytest.approx(0.5 + margin, abs=1e-5)
        grad_mean, grad_std = th.autograd.grad(gap.sum(), (mean, log_std))
        assert th.equal(grad_mean[0], th.zeros(2)) and th.equal(grad_std[0], th.zeros(2))  # nothing above
        assert (grad_mean[1].abs() > 1e-3).all() and (grad_std[1].abs() > 1e-3).all()  # both, below
    gap, _ = matched_entropy_gap(mean, log_std, reference, margin=-0.6)  # a margin below: nothing to close
    assert th.equal(gap, th.zeros(2))


def test_the_generators_entropy_term_reaches_the_reference_mean():
    """The reference is certain where |s_0| is large (its mean there is far from 0) with the same spread everywhere:
    only the mean tells where it is uncertain. Eq. 4 with the default estimator moves the boundary states toward
    s_0 = 0; with the mean held fixed (``"squashed"``) the entropy term has nothing to climb."""
    from sb3_bcql.bcql.generators import policy_entropy

    states = th.randn(1024, 3, generator=th.Generator().manual_seed(0)) * 0.3
    states[:, 0] += 2.0

    def reference(s):
        return 3.0 * s[:, :1].expand(-1, 2), th.full((s.shape[0], 2), -1.0)

    probe = states[:8].clone().requires_grad_(True)
    (grad,) = th.autograd.grad(policy_entropy(*reference(probe)).sum(), probe)
    assert (grad[:, 0] < 0).all() and th.equal(grad[:, 1:], th.zeros(8, 2))  # toward s_0 = 0, through the mean

    moved = {}
    for estimator in ("quadrature", "squashed"):
        th.manual_seed(0)
        generator = BoundaryStateGenerator(3, entropy_weight=5.0, net_arch=[32, 32], learning_rate=1e-3,
                                           entropy_estimator=estimator, seed=0)  # fmt: skip
        generator.fit(states, reference, n_steps=200, batch_size=128)
        moved[estimator] = float((generator.sample(states)[:, 0] - states[:, 0]).mean())
    # measured (generator seeds 0-2): quadrature -1.99 to -2.00, squashed -0.01 to +0.06 (the discriminator's pull)
    assert moved["quadrature"] < -0.3 and abs(moved["squashed"]) < 0.1


def test_auto_beta_picks_the_smallest_value_that_makes_the_reference_uncertain():
    """A reference whose spread grows with |s_0|: beta_G 0 leaves the states at the data (no entropy gain), the next
    value of the grid moves them to where it is uncertain, and the fit stops there; an unreachable margin keeps the
    largest value, with a warning."""
    states = th.randn(1024, 3, generator=th.Generator().manual_seed(0)) * 0.3

    def reference(s):
        return th.zeros(s.shape[0], 1), s[:, :1].abs() * 4.0 - 2.0

    def auto(margin):
        th.manual_seed(0)
        generator = BoundaryStateGenerator(3, entropy_weight="auto", auto_grid=[2.0, 0.0, 20.0], auto_margin=margin,
                                           net_arch=[32, 32], learning_rate=3e-3, seed=0)  # fmt: skip
        generator.fit(states, reference, n_steps=300, batch_size=128)
        return generator

    # measured gains over the data at this seed: beta_G 0 -0.008 nats, 2 +0.425 (the fit varies with the seed: at
    # generator seed 2, beta_G 2 gains -0.34 and 20 is chosen; the seed is fixed)
    generator = auto(0.2)
    assert generator.auto_grid == (0.0, 2.0, 20.0)  # tried smallest first
    assert [row["entropy_weight"] for row in generator.auto_history] == [0.0, 2.0]
    assert [row["met"] for row in generator.auto_history] == [0.0, 1.0]
    assert generator.chosen_entropy_weight == 2.0
    restored = BoundaryStateGenerator(3, entropy_weight="auto", net_arch=[32, 32])
    restored.load_state_dict(generator.state_dict())  # the choice is saved with the weights
    assert restored.chosen_entropy_weight == 2.0 and bool(restored.fitted)
    with pytest.warns(UserWarning, match="no beta_G"):
        generator = auto(50.0)
    assert generator.chosen_entropy_weight == 20.0 and len(generator.auto_history) == 3
    with pytest.raises(ValueError, match="'auto'"):
        BoundaryStateGenerator(3, entropy_weight="automatic")


def test_matched_policy_ends_as_uncertain_as_the_reference_and_sampled_past_it(pendulum_random, uncertain_reference):
    """A policy made certain at the start (log std -3), with almost no SAC entropy bonus: the matched term raises its
    entropy at the boundary states to the reference's and stops; the literal term raises it to near the most a
    1-D squashed policy can have (log 2 = 0.69). Measured (seeds 0-4, 400 steps): the matched policy's mean excess
    over the reference 0.05-0.10 nats, its mean shortfall 0.007-0.014; the sampled one's excess 0.27-0.32."""
    diagnostics = {}
    for estimator in ("sampled", "matched"):
        model = BCQL(
            "MlpPolicy", None, dataset=pendulum_random, seed=0, reference_policy=uncertain_reference,
            boundary_entropy_estimator=estimator, ent_coef=1e-4, actor_learning_rate=3e-3, generator_steps=50,
            generator_kwargs=dict(net_arch=[32, 32]), **NETS,
        )  # fmt: skip
        with th.no_grad():
            model.actor.log_std.bias.fill_(-3.0)
        diagnostics[estimator] = model.learn(400).boundary_diagnostics(512)
    matched, sampled = diagnostics["matched"], diagnostics["sampled"]
    assert abs(matched["policy_entropy_excess_generated"]) < 0.15
    assert matched["policy_entropy_gap_generated"] < 0.03
    assert sampled["policy_entropy_excess_generated"] > 0.2
    assert "train/boundary_entropy_gap" in model._metric_sums and "train/boundary_ref_entropy" in model._metric_sums
