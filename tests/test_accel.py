"""The blocked critic evaluation: SB3's critic values and autograd gradients, up to float rounding."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from test_cql import TINY, flat, train_on_one_batch
from torch import nn
from torch.nn import functional as F

from sb3_bcql import CQL
from sb3_bcql.accel.blocked_critic import (
    BlockedQValues,
    _BlockedMLPQ,
    _buffers,
    _relu_,
    _relu_backward_,
    _StackedMLPQ,
    activation_row_width,
    blocked_q_values,
    cache_sized_block_rows,
    first_layer_inputs,
    supports_blocked_critic,
)
from sb3_bcql.accel.compiled import MIN_RECOMPILE_LIMIT

OBS_DIM, ACT_DIM, N_OBS, N_SAMPLES = 5, 3, 7, 9


def block_rows(model) -> int:
    """The rows per block of ``model``'s blocked critic; 0 when its critics take SB3's forward."""
    many_actions_q = model.forwards.many_actions_q
    return many_actions_q.block_rows if isinstance(many_actions_q, BlockedQValues) else 0


def make_critic(net_arch, activation_fn=nn.ReLU, n_critics=2) -> ContinuousCritic:
    obs_space = spaces.Box(-1, 1, (OBS_DIM,), np.float32)
    action_space = spaces.Box(-1, 1, (ACT_DIM,), np.float32)
    th.manual_seed(0)
    return ContinuousCritic(
        obs_space, action_space, net_arch, FlattenExtractor(obs_space), OBS_DIM, activation_fn, n_critics=n_critics
    )


def inputs(dtype=th.float32):
    generator = th.Generator().manual_seed(1)
    obs = th.randn(N_OBS, OBS_DIM, generator=generator, dtype=dtype)
    actions = th.rand(N_SAMPLES, N_OBS, ACT_DIM, generator=generator, dtype=dtype) * 2 - 1
    # a loss weighting every (critic, sample, state) differently, so that no gradient is symmetric
    weights = th.randn(2, N_SAMPLES, N_OBS, generator=generator, dtype=dtype)
    return obs.requires_grad_(True), actions.requires_grad_(True), weights


def sb3_values(critic, obs, actions):
    """SB3's own forward, one call per sample: ``(n_critics, K, B)``."""
    per_sample = [th.cat(critic(obs, actions[k]), dim=1).t() for k in range(actions.shape[0])]
    return th.stack(per_sample, dim=1)


def gradients(critic, obs, actions, values, weights):
    (values * weights).sum().backward()
    grads = [obs.grad.clone(), actions.grad.clone(), *(p.grad.clone() for p in critic.parameters())]
    for tensor in (obs, actions, *critic.parameters()):
        tensor.grad = None
    return grads


@pytest.mark.parametrize("net_arch", [[16], [16, 8, 12]])
@pytest.mark.parametrize("block_rows", [1, 2 * N_OBS, 4 * N_OBS, 1000])  # 1 sample per block, uneven, one block
def test_values_and_gradients_match_sb3(net_arch, block_rows):
    critic = make_critic(net_arch)
    obs, actions, weights = inputs()
    expected = sb3_values(critic, obs, actions)
    expected_grads = gradients(critic, obs, actions, expected, weights)
    values = blocked_q_values(critic, obs, actions, block_rows)
    grads = gradients(critic, obs, actions, values, weights)
    assert values.shape == (2, N_SAMPLES, N_OBS)
    th.testing.assert_close(values, expected, rtol=1e-5, atol=1e-6)
    assert len(grads) == 2 + 2 * 2 * (len(net_arch) + 1)
    for ours, theirs in zip(grads, expected_grads, strict=True):
        assert theirs.abs().max() > 0
        th.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-5)


def test_gradients_pass_gradcheck_in_float64():
    critic = make_critic([6, 4]).double()
    obs, actions, _ = inputs(th.float64)
    params = [p for layer in critic.q_networks[0][::2] for p in (layer.weight, layer.bias)]

    def q(obs, actions, *params):
        hidden = [th.empty(N_SAMPLES, N_OBS, width, dtype=th.float64) for width in (6, 4)]
        scratch = [th.empty(2 * N_OBS, width, dtype=th.float64) for width in (6, 4)]
        first_inputs = first_layer_inputs(obs.detach(), actions.detach(), th.float64)
        return _BlockedMLPQ.apply(obs, actions, first_inputs, 2, None, hidden, scratch, *params)

    assert th.autograd.gradcheck(q, (obs, actions, *params))


@pytest.mark.parametrize(("net_arch", "n_critics"), [([5], 2), ([6, 4], 2), ([3, 4, 2], 2), ([6, 4], 1), ([6, 4], 3)])
def test_stacked_16_bit_layout_passes_gradcheck_in_float64(net_arch, n_critics):
    """The bf16 path's function (all critics in batched matmuls, biases in bias columns of padded
    rows, the output layer's weights folded into the matrices after it), run in float64: exact
    gradients for every critic, the observations and the actions."""
    critic = make_critic(net_arch, n_critics=n_critics).double()
    obs, actions, _ = inputs(th.float64)
    params = [p for q_net in critic.q_networks for layer in q_net[::2] for p in (layer.weight, layer.bias)]

    def q(obs, actions, *params):
        # blocks of 2 samples: four of 2 * N_OBS rows, the last of N_OBS; rows [h, 1, 0, ...]
        sizes = [2 * N_OBS] * 4 + [N_OBS]
        shapes = [(n_critics, rows, width + 1 + index) for rows in sizes for index, width in enumerate(net_arch)]
        hidden = _buffers(None, "h", shapes, th.float64, obs.device, net_arch * len(sizes))
        scratch = {r: [th.empty(n_critics, r, width, dtype=th.float64) for width in net_arch] for r in set(sizes)}
        first_inputs = first_layer_inputs(obs.detach(), actions.detach(), th.float64)
        return _StackedMLPQ.apply(obs, actions, first_inputs, 2, th.float64, hidden, scratch, *params)

    values = q(obs, actions, *params)
    th.testing.assert_close(values, sb3_values(critic, obs, actions))
    assert th.autograd.gradcheck(q, (obs, actions, *params))


@pytest.mark.parametrize(("net_arch", "block_rows"), [([64, 64], 3 * N_OBS), ([16, 8, 12], 2 * N_OBS), ([16], 1000)])
def test_bf16_errs_no_more_than_sb3_under_autocast(net_arch, block_rows):
    critic = make_critic(net_arch)
    obs, actions, weights = inputs()
    fp32 = blocked_q_values(critic, obs, actions, block_rows)
    fp32_grads = gradients(critic, obs, actions, fp32, weights)
    bf16 = blocked_q_values(critic, obs, actions, block_rows, th.bfloat16)
    bf16_grads = gradients(critic, obs, actions, bf16, weights)
    with th.autocast("cpu", dtype=th.bfloat16):
        autocast = sb3_values(critic, obs, actions).float()
    autocast_grads = gradients(critic, obs, actions, autocast, weights)
    assert bf16.dtype == th.float32 and not th.equal(bf16, fp32)  # computed in bf16, returned in fp32
    th.testing.assert_close(bf16, fp32, rtol=0.02, atol=0.01)

    def error(grad, exact):
        return ((grad - exact).norm() / exact.norm()).item()

    # bf16 gradients are rough either way (autocast: up to 17% relative error here); ours are no
    # rougher: measured at most 1.19x autocast's error, +0.003
    for ours, theirs, exact in zip(bf16_grads, autocast_grads, fp32_grads, strict=True):
        assert error(ours, exact) <= 1.25 * error(theirs, exact) + 0.01


@pytest.mark.parametrize("dtype", [th.bfloat16, th.float16])
def test_16_bit_relu_on_the_bits_is_relu(dtype):
    finfo = th.finfo(dtype)
    special = [0.0, -0.0, finfo.tiny, -finfo.tiny, finfo.tiny / 4, -finfo.tiny / 4, finfo.max, -finfo.max]
    special += [float("inf"), float("-inf"), 1.0, -1.0]
    values = th.cat([th.tensor(special), th.randn(1000) * 10]).to(dtype)
    relu = _relu_(values.clone())
    assert relu.dtype == dtype and th.equal(relu, th.relu(values.float()).to(dtype))
    assert not th.signbit(relu).any()  # -0 becomes +0
    grad = th.randn(values.shape).to(dtype)
    expected = th.where(relu.float() > 0, grad.float(), 0.0).to(dtype)
    assert th.equal(_relu_backward_(grad.clone(), relu), expected)
    assert (expected == 0).any() and (expected != 0).any()


def test_bf16_rows_end_in_the_bias_column_and_padding():
    """In bf16 a hidden row is [h, 1, 0, ...], a multiple of 32 values; the forward writes only h."""
    assert [activation_row_width(w, th.bfloat16) for w in (8, 31, 32, 256)] == [32, 32, 64, 288]
    assert activation_row_width(256, th.float32) == 256
    critic = make_critic([16, 40])
    obs, actions, weights = inputs()
    workspace: dict = {}
    for _ in range(2):  # the second call writes into the first call's buffers
        values = blocked_q_values(critic, obs, actions, 2 * N_OBS, th.bfloat16, workspace)
        (values * weights).sum().backward()
    # both critics, (2, rows, row width) per block (four of 2 samples, one of 1) and layer
    activations = workspace["stacked", th.bfloat16, obs.device]
    assert [tuple(t.shape) for t in activations] == [(2, 2 * N_OBS, 32), (2, 2 * N_OBS, 64)] * 4 + [
        (2, N_OBS, 32),
        (2, N_OBS, 64),
    ]
    for hidden, width in zip(activations, [16, 40] * 5, strict=True):
        assert (hidden[..., width] == 1).all() and (hidden[..., width + 1 :] == 0).all()
        assert (hidden[..., :width] > 0).any() and (hidden[..., :width] >= 0).all()


def test_bf16_takes_no_fresh_memory_per_call():
    critic = make_critic([16, 16])
    obs, actions, weights = inputs()
    workspace: dict = {}
    for call in range(2):
        values = blocked_q_values(critic, obs, actions, 2 * N_OBS, th.bfloat16, workspace)
        (values * weights).sum().backward()
        pointers = {key: [t.data_ptr() for t in tensors] for key, tensors in workspace.items()}
        if call == 0:
            first = pointers
            # the activations (2, rows, R) per block and layer, and the scratch (2, rows, H) per block size, in bf16
            assert len(workspace) == 2
            assert all(t.dtype == th.bfloat16 for tensors in workspace.values() for t in tensors)
    assert pointers == first
    assert all(p.grad is not None and p.grad.abs().max() > 0 for p in critic.parameters())


def test_workspace_is_reused_and_an_overwritten_one_is_refused():
    critic = make_critic([16, 16])
    obs, actions, weights = inputs()
    workspace: dict = {}
    first = blocked_q_values(critic, obs, actions, 2 * N_OBS, workspace=workspace)
    buffers = [t.data_ptr() for pair in workspace.values() for t in pair]
    assert len(buffers) == 2 * 2 * 2  # two critics, two hidden layers, activations and scratch
    (first * weights).sum().backward()
    second = blocked_q_values(critic, obs, actions, 2 * N_OBS, workspace=workspace)
    assert [t.data_ptr() for pair in workspace.values() for t in pair] == buffers
    th.testing.assert_close(second, first)
    # a third call before the second's backward overwrites what that backward needs: refused, not wrong
    blocked_q_values(critic, obs, actions, 2 * N_OBS, workspace=workspace)
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        (second * weights).sum().backward()


def test_which_critics_are_supported():
    assert supports_blocked_critic(make_critic([8, 8]))
    assert not supports_blocked_critic(make_critic([8, 8], activation_fn=nn.Tanh))
    assert not supports_blocked_critic(make_critic([]))  # no hidden layer
    assert not supports_blocked_critic(nn.Linear(3, 1))
    unequal = make_critic([8, 8])
    unequal.q_networks[1] = nn.Sequential(nn.Linear(OBS_DIM + ACT_DIM, 4), nn.ReLU(), nn.Linear(4, 1))
    assert not supports_blocked_critic(unequal)  # the bf16 path stacks the critics' weights


def test_default_blocks_hold_about_2_mib_of_activations():
    assert cache_sized_block_rows(make_critic([256, 256])) == 2048
    assert cache_sized_block_rows(make_critic([64, 256, 32])) == 2048  # the widest layer counts
    assert cache_sized_block_rows(make_critic([64, 64])) == 8192
    assert cache_sized_block_rows(make_critic([256, 256]), dtype=th.bfloat16) == 4096


def test_cql_takes_the_blocked_path_where_it_applies(pendulum_random, tmp_path):
    tiny = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=16, cql_n_actions=3, seed=0)
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **tiny)
    assert block_rows(model) == cache_sized_block_rows(model.critic) > 0
    bf16_rows = cache_sized_block_rows(model.critic, cache_bytes=2**22, dtype=th.bfloat16)  # 4 MiB in bf16
    assert block_rows(CQL("MlpPolicy", None, dataset=pendulum_random, use_bf16=True, **tiny)) == bf16_rows
    assert block_rows(CQL("MlpPolicy", None, dataset=pendulum_random, use_bf16=True, compile=True, **tiny)) == bf16_rows
    plain = CQL("MlpPolicy", None, dataset=pendulum_random, critic_block_rows=0, **tiny)
    assert block_rows(plain) == 0
    plain.save(tmp_path / "plain")
    assert block_rows(CQL.load(tmp_path / "plain", dataset=pendulum_random)) == 0
    tanh = dict(tiny, policy_kwargs=dict(net_arch=[16, 16], activation_fn=nn.Tanh))
    model = CQL("MlpPolicy", None, dataset=pendulum_random, **tanh)
    assert block_rows(model) == 0
    model.learn(3)  # SB3's forward instead
    with pytest.raises(ValueError, match="critic_block_rows"):
        CQL("MlpPolicy", None, dataset=pendulum_random, critic_block_rows=-1, **tiny)


def test_blocked_and_sb3_critic_give_the_same_update(pendulum_random):
    from stable_baselines3.common.logger import Logger

    tiny = dict(policy_kwargs=dict(net_arch=[32, 32]), batch_size=32, cql_n_actions=4, seed=0)
    models = {rows: CQL("MlpPolicy", None, dataset=pendulum_random, critic_block_rows=rows, **tiny) for rows in (0, 64)}
    batch = models[0].replay_buffer.sample(32)
    for model in models.values():
        model.replay_buffer.sample = lambda *_a, **_k: batch
        model.set_logger(Logger(folder=None, output_formats=[]))
        th.manual_seed(3)
        model.train(1, 32)
    plain, blocked = models[0], models[64]
    for key in ("train/critic_loss", "train/cql_loss", "train/actor_loss"):
        assert blocked._metric_sums[key].item() == pytest.approx(plain._metric_sums[key].item(), rel=1e-5)
    before = CQL("MlpPolicy", None, dataset=pendulum_random, **tiny).critic
    moved = max((a - b).abs().max().item() for a, b in zip(plain.critic.parameters(), before.parameters()))
    assert moved > 1e-4
    diff = max((a - b).abs().max().item() for a, b in zip(plain.critic.parameters(), blocked.critic.parameters()))
    assert diff < 1e-6  # measured 4e-9 to 1.5e-8 over seeds 0-2 (one Adam step moves weights by 3e-4)


# ---------------------------------------------------------------- bf16 and compile, on whole updates
def test_bf16_matches_fp32_up_to_rounding(pendulum_random):
    fp32 = CQL("MlpPolicy", None, dataset=pendulum_random, **TINY)
    bf16 = CQL("MlpPolicy", None, dataset=pendulum_random, use_bf16=True, **TINY)
    initial = {name: p.detach().clone() for name, p in fp32.critic.named_parameters()}
    train_on_one_batch(fp32, bf16, steps=1, batch_size=64)
    losses = {name: model._metric_sums["train/critic_loss"].item() for name, model in (("fp32", fp32), ("bf16", bf16))}
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.03)
    # the critics' first Adam update, about +-lr per weight, points the same way in bf16 (the blocked critic's
    # bf16 backward) as in fp32: measured cosines 0.75 (first layers' weights, whose smallest gradients flip
    # sign under rounding) to 1.0 (the other layers)
    for (name, p32), p16 in zip(fp32.critic.named_parameters(), bf16.critic.parameters(), strict=True):
        step32, step16 = (p32 - initial[name]).flatten(), (p16 - initial[name]).flatten()
        assert step16.abs().max() > 0
        assert F.cosine_similarity(step32, step16, dim=0) > 0.6, name


def test_compile_gives_the_updates_of_eager(pendulum_random):
    eager, compiled = (CQL("MlpPolicy", None, dataset=pendulum_random, compile=flag, **TINY) for flag in (False, True))
    train_on_one_batch(eager, compiled, steps=2)  # the second step runs the compiled code on updated weights
    for key in ("train/critic_loss", "train/actor_loss"):
        assert compiled._metric_sums[key].item() == pytest.approx(eager._metric_sums[key].item(), rel=1e-6)
    moved = (flat(eager.policy) - flat(CQL("MlpPolicy", None, dataset=pendulum_random, **TINY).policy)).abs().max()
    assert moved > 1e-4
    # measured: 1.2e-10 (float rounding of the compiled kernels)
    assert (flat(eager.policy) - flat(compiled.policy)).abs().max().item() < 1e-6
    # each compiled model adds variants of SB3's shared forwards: the limit PyTorch stops compiling at is raised
    assert th._dynamo.config.recompile_limit >= MIN_RECOMPILE_LIMIT


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(compile=True, compile_mode="fast"), "`compile_mode` must be None or one of"),
        (dict(compile_mode="reduce-overhead"), "needs `compile=True`"),
    ],
)
def test_bad_compile_mode_is_refused_before_any_work(pendulum_random, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CQL("MlpPolicy", None, dataset=pendulum_random, **kwargs, **TINY)


def test_compile_mode_reaches_torch_compile_and_keeps_the_updates(pendulum_random, monkeypatch):
    modes = []
    compile_ = th.compile

    def recording_compile(fn, *args, **kwargs):
        modes.append(kwargs.get("mode"))
        return compile_(fn, *args, **kwargs)

    monkeypatch.setattr(th, "compile", recording_compile)
    options = {"eager": dict(), "reduce-overhead": dict(compile=True, compile_mode="reduce-overhead")}
    models = {name: CQL("MlpPolicy", None, dataset=pendulum_random, **o, **TINY) for name, o in options.items()}
    assert modes == ["reduce-overhead"] * 3  # the critic, the target critic and the actor
    # CUDA graphs are recorded on GPUs only: on CPU the mode compiles as the default does
    assert th.compiler.cudagraph_mark_step_begin not in models["reduce-overhead"].forwards.step_hooks
    train_on_one_batch(*models.values(), steps=2)
    # measured: 1.2e-10, as for the default mode
    assert (flat(models["eager"].policy) - flat(models["reduce-overhead"].policy)).abs().max().item() < 1e-6
