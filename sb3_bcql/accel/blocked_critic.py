"""``critic_block_rows``: the critics on many actions per state, block by block, with a hand-written backward.

CQL's critic loss evaluates every critic on ``1 + 3N`` actions per state: ``(1 + 3N) * B`` rows
(7936 at batch 256 and ``N = 10``). Under autograd every hidden layer then makes a large activation
that goes through memory for the matmul, again for the ReLU, again for the ReLU's backward and again
for the bias gradient; on a CPU that traffic costs about as much as the matmuls. Here the rows are
taken a few samples at a time, a block small enough to stay in a core's cache, and the bias add, the
ReLU and its backward run on data the matmul has just written.

Two more savings use the structure of SB3's critic ``Q(s, a) = MLP([s, a])``:

- in fp32 the first layer's state part ``W_s s + b`` is computed once per state, not once per
  (state, action) row;
- the first layer's weight and bias gradients come from one matmul per block with the rows'
  inputs ``[s, a, 1]``, and the input gradient (the data and sampled actions need none) is skipped.

In bf16, where PyTorch's elementwise CPU kernels cost about as much as a block's matmul, the biases ride
in the matmuls: every layer's input rows end in a column of ones, ``[s, a, 1]`` for the first layer and
``[h, 1, 0, ...]`` for the others, so one matmul with ``[W, b]`` gives a layer's output and one with the
rows gives its weight and bias gradients together (no bias copy, no bias-gradient sum). The hidden
activations' rows are padded with zeros to a multiple of 32 values (288 at 256 units), the width AMX's
bf16 tiles take. The ReLU and its backward run on the activations' bits read as int16, where they are
integer comparisons (:func:`_relu_`).

In bf16 all critics also go through every layer together (:class:`_StackedMLPQ`): one batched matmul
(``bmm``) of their stacked weights instead of one matmul per critic, with half as many elementwise
calls; and the output layer's backward writes no outer product: the gradient at the last hidden layer is
``(g w_L^T) * [h > 0] = (g * [h > 0]) diag(w_L)``, so one pass writes ``g * [h > 0]`` and ``w_L`` scales
the small matrices it meets next (the next layer's weights, or the first layer's gradients).

Every activation and scratch gradient is written into a workspace kept between steps
(:class:`BlockedQValues`), so that a step allocates nothing large: a fresh multi-megabyte tensor costs
page faults and zeroing whenever the allocator has handed its memory back to the OS.

The values and gradients are those of SB3's ``ContinuousCritic.forward`` under autograd, up to float
rounding (``tests/test_accel.py``). What each saving measured: the performance page of the
documentation and ``benchmarks/README.md``.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_bcql.accel.options import SpeedOptions


def supports_blocked_critic(critic: nn.Module) -> bool:
    """Whether ``critic`` is one this module computes: SB3's ``ContinuousCritic`` with flattened
    observations and Q-networks of ``Linear``, ``ReLU``, ..., ``Linear(., 1)`` (at least one hidden
    layer), all of the same shapes (SB3 builds them so). Other critics (another activation, a CNN) take
    SB3's forward."""
    if not isinstance(critic, ContinuousCritic) or type(critic.features_extractor) is not FlattenExtractor:
        return False
    shapes = {tuple(p.shape for p in q_net.parameters()) for q_net in critic.q_networks}
    if len(shapes) != 1:  # the 16-bit path stacks the critics' weights
        return False
    for q_net in critic.q_networks:
        layers = list(q_net.children())
        if len(layers) < 3 or len(layers) % 2 == 0 or layers[-1].out_features != 1:
            return False
        for i, layer in enumerate(layers):
            expected = nn.Linear if i % 2 == 0 else nn.ReLU
            if type(layer) is not expected or (expected is nn.Linear and layer.bias is None):
                return False
    return True


def cache_sized_block_rows(critic: ContinuousCritic, cache_bytes: int = 2**21, dtype: th.dtype = th.float32) -> int:
    """Rows per block such that one layer's activations of a block in ``dtype`` take about
    ``cache_bytes`` (default 2 MiB, a core's L2 cache): in fp32 2048 rows at 256 units, 8192 at 64; in
    bf16 twice as many."""
    widest = max(layer.out_features for q_net in critic.q_networks for layer in _linears(q_net)[:-1])
    element_bytes = th.empty((), dtype=dtype).element_size()
    return max(1, cache_bytes // (element_bytes * widest))


def blocked_q_values(
    critic: ContinuousCritic,
    obs: th.Tensor,
    actions: th.Tensor,
    block_rows: int,
    dtype: th.dtype | None = None,
    workspace: dict | None = None,
) -> th.Tensor:
    """``Q_i(s_b, a_kb)`` for every critic ``i``, as SB3's ``critic(obs, actions_k)`` for each ``k``.

    :param critic: a critic for which :func:`supports_blocked_critic` holds
    :param obs: ``(B, *obs_shape)`` observations
    :param actions: ``(K, B, A)`` actions, ``K`` per observation
    :param block_rows: about this many rows (whole samples of ``B`` rows, at least one) per block
    :param dtype: the matmuls' dtype (``th.bfloat16`` for the bf16 mode); ``None``: the weights'.
        Weight gradients are accumulated in the weights' dtype. A 16-bit dtype takes all critics
        together (:class:`_StackedMLPQ`), a wider one each critic on its own (:class:`_BlockedMLPQ`)
    :param workspace: a dict kept by the caller between calls: the activations (and the backward's
        scratch gradients) are written into the tensors it holds instead of freshly allocated ones.
        A fresh multi-megabyte tensor costs page faults and zeroing on first touch whenever the
        allocator has handed the memory back to the OS. Writing into a
        buffer still saved for an earlier call's backward bumps its version counter, so that
        backward then raises instead of using overwritten values
    :return: ``(n_critics, K, B)`` Q-values in the weights' dtype
    """
    obs = obs.reshape(obs.shape[0], -1)
    n_samples, n_obs, _ = actions.shape
    block_samples = max(1, block_rows // n_obs)
    compute_dtype = dtype or _linears(critic.q_networks[0])[0].weight.dtype
    first_inputs = first_layer_inputs(obs.detach(), actions.detach(), compute_dtype)  # for every critic
    # list slices: slicing a Sequential would build a new module each step
    linears = [_linears(q_net) for q_net in critic.q_networks]
    widths = [layer.out_features for layer in linears[0][:-1]]
    if compute_dtype.itemsize == 2:  # all critics at once, in batched matmuls
        n_critics = len(linears)
        # one contiguous (C, rows, R) tensor per block and layer: bmm on a slice of a larger buffer (a
        # batch stride longer than the rows) is several times slower for the weight gradient
        block_sizes = [min(block_samples, n_samples - start) * n_obs for start in range(0, n_samples, block_samples)]
        stored = [(n_critics, size, activation_row_width(w, compute_dtype)) for size in block_sizes for w in widths]
        hidden = _buffers(workspace, "stacked", stored, compute_dtype, obs.device, widths * len(block_sizes))
        sizes = sorted(set(block_sizes))  # the scratch gradients of one block at a time: one set per block size
        flat = _buffers(
            workspace, "stacked grad", [(n_critics, r, w) for r in sizes for w in widths], compute_dtype, obs.device
        )
        scratch = {r: flat[i * len(widths) : (i + 1) * len(widths)] for i, r in enumerate(sizes)}
        params = [p for q_linears in linears for layer in q_linears for p in (layer.weight, layer.bias)]
        return _StackedMLPQ.apply(obs, actions, first_inputs, block_samples, compute_dtype, hidden, scratch, *params)
    rows = min(block_samples, n_samples) * n_obs  # per block
    values = []
    for index, q_linears in enumerate(linears):
        hidden = _buffers(workspace, index, [(n_samples, n_obs, w) for w in widths], compute_dtype, obs.device)
        grads = _buffers(workspace, ("grad", index), [(rows, w) for w in widths], compute_dtype, obs.device)
        params = [p for layer in q_linears for p in (layer.weight, layer.bias)]
        values.append(_BlockedMLPQ.apply(obs, actions, first_inputs, block_samples, dtype, hidden, grads, *params))
    return th.stack(values)


def _linears(q_net: nn.Module) -> list[nn.Linear]:
    """The ``Linear`` layers of a Q-network for which :func:`supports_blocked_critic` holds."""
    return [layer for layer in q_net.children() if isinstance(layer, nn.Linear)]


def first_layer_inputs(obs: th.Tensor, actions: th.Tensor, dtype: th.dtype) -> th.Tensor:
    """``[s_b, a_kb, 1]`` for every row ``(k, b)``, shape ``(K, B, S + A + 1)``: one matmul with a
    block's rows gives the first layer's weight and bias gradients together."""
    n_samples, n_obs, _ = actions.shape
    ones = actions.new_ones(n_samples, n_obs, 1, dtype=dtype)
    return th.cat([obs.to(dtype).expand(n_samples, -1, -1), actions.to(dtype), ones], dim=2)


def activation_row_width(width: int, dtype: th.dtype) -> int:
    """How many values a row of a hidden layer of ``width`` units takes in the activations: ``width`` in
    fp32; in 16-bit dtypes the ``width`` values, a 1 (for the next layer's bias) and zeros up to a
    multiple of 32 (see the module docstring)."""
    if dtype.itemsize > 2:
        return width
    return -(-(width + 1) // 32) * 32


def _buffers(
    workspace: dict | None,
    key: object,
    shapes: Sequence[tuple[int, ...]],
    dtype: th.dtype,
    device: th.device,
    widths: list[int] | None = None,
) -> list[th.Tensor]:
    """Tensors of ``shapes`` for ``key`` (a Q-network's activations or scratch): from ``workspace`` when
    they fit. With ``widths``, a new tensor wider than its width gets a column of ones at ``width`` and
    zeros after it, which the forward never overwrites."""
    key = (key, dtype, device)
    buffers = None if workspace is None else workspace.get(key)
    if buffers is None or [tuple(b.shape) for b in buffers] != shapes:
        buffers = [th.empty(shape, dtype=dtype, device=device) for shape in shapes]
        for buffer, width in zip(buffers, widths or [shape[-1] for shape in shapes], strict=True):
            if buffer.shape[-1] > width:
                buffer[..., width:] = 0
                buffer[..., width] = 1
        if workspace is not None:
            workspace[key] = buffers
    return buffers


def _with_bias_column(weight: th.Tensor, bias: th.Tensor, row_width: int) -> th.Tensor:
    """``[W, b, 0, ...]``, ``row_width`` columns: the layer on input rows ``[h, 1, 0, ...]`` in one matmul."""
    padding = weight.new_zeros(weight.shape[0], row_width - weight.shape[1] - 1)
    return th.cat([weight, bias.unsqueeze(1), padding], dim=1)


def _relu_(x: th.Tensor) -> th.Tensor:
    """``relu`` in place. In a 16-bit float dtype it clamps the tensor's bits, read as int16, at 0: a
    float with its sign bit set (a negative number, ``-0``, ``-inf``) becomes ``+0``, any other stays.
    The same as ``relu`` for every number, and several times as fast as PyTorch's bf16 CPU kernel.
    (A NaN with its sign bit set would become 0; the data are checked finite when loaded.)"""
    if x.element_size() == 2 and x.is_floating_point():
        x.view(th.int16).clamp_min_(0)
        return x
    return x.relu_()


def _relu_backward_(grad: th.Tensor, output: th.Tensor, out: th.Tensor | None = None) -> th.Tensor:
    """``grad * [output > 0]`` for ``output = relu(.)``, written into ``out`` (default: ``grad``, in place;
    ``grad`` may broadcast to ``out``). In a 16-bit float dtype the test runs on the bits as int16 (a
    float is ``> 0`` exactly when its bits are, for any number), several times as fast as PyTorch's bf16
    CPU kernel."""
    out = grad if out is None else out
    bits, output_bits, out_bits = grad, output, out
    if grad.element_size() == 2 and grad.is_floating_point():
        bits, output_bits, out_bits = grad.view(th.int16), output.view(th.int16), out.view(th.int16)
    th.ops.aten.threshold_backward.grad_input(bits, output_bits, 0, grad_input=out_bits)
    return out


def _scale_rows(matrices: th.Tensor, scale: th.Tensor | None) -> th.Tensor:
    """``diag(scale) M`` for each critic's ``M`` in ``matrices`` ``(C, H, n)``; ``scale``: ``(C, 1, H)`` or None."""
    return matrices if scale is None else matrices * scale.transpose(1, 2)


def _scale_columns(matrices: th.Tensor, scale: th.Tensor | None) -> th.Tensor:
    """``M diag(scale)`` for each critic's ``M`` in ``matrices`` ``(C, n, H)``; ``scale``: ``(C, 1, H)`` or None."""
    return matrices if scale is None else matrices * scale


class _BlockedMLPQ(th.autograd.Function):
    """One Q-network ``Linear, ReLU, ..., Linear(., 1)`` on ``[s_b, a_kb]`` for all ``k, b``, in fp32
    (or any dtype wider than 16 bits).

    ``hidden``: the tensors ``(K, B, H_l)`` the activations are written into; ``scratch``: ``(rows, H_l)``
    tensors for the backward's gradients at the hidden layers, one block at a time.

    Forward, per block of samples ``k``: ``h_0 = relu(W_a a + (W_s s + b_0))``,
    ``h_l = relu(W_l h_(l-1) + b_l)``, ``q = W_L h_(L-1) + b_L``.
    Backward, per block: ``g_L = dq``; for ``l = L..1``: ``dW_l += g_l^T h_(l-1)``, ``db_l += sum g_l``,
    ``g_(l-1) = (g_l W_l) * [h_(l-1) > 0]``; then ``[dW_s, dW_a, db_0] += g_0^T [s, a, 1]``,
    ``da = g_0 W_a`` and (for ``ds = G W_s``) ``G += sum_k g_0`` per state.
    """

    @staticmethod
    def forward(ctx, obs, actions, first_inputs, block_samples, dtype, hidden, scratch, *params):
        param_dtype = params[0].dtype
        dtype = dtype or param_dtype
        n_samples = actions.shape[0]
        state_dim = obs.shape[1]
        with th.autocast(obs.device.type, enabled=False):
            weights = [p.to(dtype) for p in params[0::2]]
            biases = [p.to(dtype) for p in params[1::2]]
            q = first_inputs.new_empty(actions.shape[:2])
            actions_c = actions.to(dtype).contiguous()
            w_state, w_action = weights[0][:, :state_dim], weights[0][:, state_dim:].contiguous()
            state_part = th.addmm(biases[0], obs.to(dtype), w_state.t())  # (B, H_0): once per state
            for start in range(0, n_samples, block_samples):
                block = slice(start, start + block_samples)
                h = hidden[0][block]
                th.mm(actions_c[block].flatten(0, 1), w_action.t(), out=h.flatten(0, 1))
                h = _relu_(h.add_(state_part)).flatten(0, 1)
                for layer in range(1, len(weights) - 1):
                    out = hidden[layer][block].flatten(0, 1)
                    h = _relu_(th.addmm(biases[layer], h, weights[layer].t(), out=out))
                th.addmm(biases[-1], h, weights[-1].t(), out=q[block].reshape(-1, 1))
        ctx.save_for_backward(obs, actions, first_inputs, *hidden, *weights)
        ctx.block_samples, ctx.param_dtype, ctx.scratch = block_samples, param_dtype, scratch
        return q.to(param_dtype)

    @staticmethod
    def backward(ctx, grad_q):
        obs, actions, inputs, *rest = ctx.saved_tensors
        n_hidden = (len(rest) - 1) // 2  # the hidden activations, then the weights of all layers
        hidden, weights = rest[:n_hidden], rest[n_hidden:]
        param_dtype, dtype = ctx.param_dtype, weights[0].dtype
        n_samples, n_obs, _ = actions.shape
        state_dim, action_dim = obs.shape[1], actions.shape[2]
        need_obs, need_actions = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        w_state, w_action = weights[0][:, :state_dim], weights[0][:, state_dim : state_dim + action_dim]

        def zeros(*shape: int) -> th.Tensor:
            return th.zeros(shape, dtype=param_dtype, device=obs.device)

        grad_w = [None, *(zeros(*w.shape) for w in weights[1:])]
        grad_b = [None, *(zeros(w.shape[0]) for w in weights[1:])]
        # the first layer's inputs [s, a, 1] by row: one matmul per block gives dW_s, dW_a and db_0
        # (accumulated transposed, (S + A + 1, H): faster than (H, S + A + 1))
        grad_first_t = zeros(inputs.shape[2], weights[0].shape[0])
        grad_state_part = zeros(n_obs, w_state.shape[0]) if need_obs else None
        grad_actions = th.empty(actions.shape, dtype=param_dtype, device=obs.device) if need_actions else None
        grad_q = grad_q.to(dtype)
        rows = min(ctx.block_samples, n_samples) * n_obs
        ones_row = inputs.new_ones(1, rows)  # a (1, rows) @ g matmul is faster than g.sum(0)

        def accumulate(total: th.Tensor, a: th.Tensor, b: th.Tensor) -> None:
            if dtype == param_dtype:
                total.addmm_(a, b)
            else:
                total.add_(a @ b)

        for start in range(0, n_samples, ctx.block_samples):
            block = slice(start, start + ctx.block_samples)
            g = grad_q[block].reshape(-1, 1)
            for layer in range(len(weights) - 1, 0, -1):
                h_prev = hidden[layer - 1][block].flatten(0, 1)
                accumulate(grad_w[layer], g.t(), h_prev)
                accumulate(grad_b[layer].unsqueeze(0), ones_row[:, : g.shape[0]], g)
                g_prev = ctx.scratch[layer - 1][: h_prev.shape[0]]
                th.mm(g, weights[layer], out=g_prev)
                _relu_backward_(g_prev, h_prev)
                g = g_prev
            # g: gradient at the first layer's pre-activation, rows (k, b) of this block
            accumulate(grad_first_t, inputs[block].flatten(0, 1).t(), g)
            if grad_state_part is not None:  # G = sum_k g_0 per state
                grad_state_part.add_(g.view(-1, n_obs, g.shape[1]).sum(0, dtype=param_dtype))
            if grad_actions is not None:
                grad_actions[block] = (g @ w_action).view(-1, n_obs, w_action.shape[1])

        grad_w[0], grad_b[0] = grad_first_t[:-1].t().contiguous(), grad_first_t[-1].clone()
        grad_obs = None if grad_state_part is None else grad_state_part @ w_state.to(param_dtype)
        grads = [g for pair in zip(grad_w, grad_b, strict=True) for g in pair]
        return grad_obs, grad_actions, None, None, None, None, None, *grads


class _StackedMLPQ(th.autograd.Function):
    """All ``C`` Q-networks ``Linear, ReLU, ..., Linear(., 1)`` (of the same shapes) on ``[s_b, a_kb]``
    for all ``k, b``, in a 16-bit dtype: every matmul is one batched matmul over the critics.

    ``hidden``: the tensors ``(C, rows, R_l)`` the activations are written into, one per block and hidden
    layer (the first block's layers, then the second's, ...), rows ``[h, 1, 0, ...]``
    (:func:`activation_row_width`); ``scratch``: for each block size ``rows``, ``(C, rows, H_l)`` tensors
    for the backward's gradients at the hidden layers. ``params``: the first critic's ``W_0, b_0, W_1,
    ...``, then the second's, and so on.

    Forward, per block of samples ``k``, every layer one matmul with ``[W_l, b_l, 0]`` on rows that end
    in ``[1, 0, ...]`` (``[s, a, 1]`` for the first): ``h_l = relu([W_l, b_l, 0] [h_(l-1), 1, 0])``,
    ``q = [W_L, b_L, 0] [h_(L-1), 1, 0]``. Backward, per block: ``g_L = dq``; for ``l = L..1``:
    ``[dW_l, db_l, 0] += g_l^T [h_(l-1), 1, 0]``, ``g_(l-1) = (g_l W_l) * [h_(l-1) > 0]``; then
    ``[dW_s, dW_a, db_0] += g_0^T [s, a, 1]``, ``da = sum_i g_0 W_a`` and ``ds = sum_i G W_s`` with
    ``G = sum_k g_0`` per state. ``g_(L-1)`` is kept as ``g_L * [h_(L-1) > 0]``, its factor ``diag(w_L)``
    applied to the matrices it is multiplied with (see the module docstring).
    """

    @staticmethod
    def forward(ctx, obs, actions, first_inputs, block_samples, dtype, hidden, scratch, *params):
        n_critics = hidden[0].shape[0]
        n_layers = len(params) // (2 * n_critics)
        n_samples, n_obs, _ = actions.shape
        row_widths = [first_inputs.shape[2], *(h.shape[-1] for h in hidden[: n_layers - 1])]
        with th.autocast(obs.device.type, enabled=False):
            # (C, out, R_in) per layer: [W, b, 0] of every critic, for input rows [x, 1, 0]
            per_critic = [params[i * 2 * n_layers : (i + 1) * 2 * n_layers] for i in range(n_critics)]
            weights = [
                th.stack(
                    [_with_bias_column(p[2 * layer].to(dtype), p[2 * layer + 1].to(dtype), width) for p in per_critic]
                )
                for layer, width in enumerate(row_widths)
            ]
            widths = [w.shape[1] for w in weights[:-1]]
            q = first_inputs.new_empty(n_critics, n_samples, n_obs)
            for index, start in enumerate(range(0, n_samples, block_samples)):
                block = slice(start, start + block_samples)
                block_hidden = hidden[index * (n_layers - 1) : (index + 1) * (n_layers - 1)]  # (C, rows, R_l)
                x = first_inputs[block].flatten(0, 1).expand(n_critics, -1, -1)  # the same rows for every critic
                h = block_hidden[0]  # relu on whole rows: the 1 and 0s stay
                th.bmm(x, weights[0].transpose(1, 2), out=h[..., : widths[0]])
                h = _relu_(h)
                for layer in range(1, n_layers - 1):
                    out = block_hidden[layer]
                    th.bmm(h, weights[layer].transpose(1, 2), out=out[..., : widths[layer]])
                    h = _relu_(out)
                q[:, block] = th.bmm(h, weights[-1].transpose(1, 2)).view(n_critics, -1, n_obs)
        ctx.save_for_backward(obs, actions, first_inputs, *hidden, *weights)
        ctx.block_samples, ctx.param_dtype, ctx.scratch, ctx.widths = block_samples, params[0].dtype, scratch, widths
        return q.to(params[0].dtype)

    @staticmethod
    def backward(ctx, grad_q):
        obs, actions, inputs, *rest = ctx.saved_tensors
        param_dtype, widths = ctx.param_dtype, ctx.widths
        hidden, weights = rest[: -len(widths) - 1], rest[-len(widths) - 1 :]  # activations, then all layers' weights
        dtype, n_critics = weights[0].dtype, weights[0].shape[0]
        n_samples, n_obs, _ = actions.shape
        state_dim, action_dim = obs.shape[1], actions.shape[2]
        need_obs, need_actions = ctx.needs_input_grad[0], ctx.needs_input_grad[1]

        def zeros(*shape: int) -> th.Tensor:
            return th.zeros(shape, dtype=param_dtype, device=obs.device)

        # layers 1..L: [dW_l, db_l, 0] together, the shape of the weights with their bias column
        grad_w = [None, *(zeros(*w.shape) for w in weights[1:])]
        # the first layer's [dW_s, dW_a, db_0], transposed: (C, S + A + 1, H_0)
        grad_first_t = zeros(n_critics, inputs.shape[2], weights[0].shape[1])
        grad_state_part = zeros(n_critics, n_obs, weights[0].shape[1]) if need_obs else None
        grad_actions = th.empty(actions.shape, dtype=param_dtype, device=obs.device) if need_actions else None
        w_action = weights[0][:, :, state_dim : state_dim + action_dim]
        grad_q = grad_q.to(dtype)
        for index, start in enumerate(range(0, n_samples, ctx.block_samples)):
            block = slice(start, start + ctx.block_samples)
            block_hidden = hidden[index * len(widths) : (index + 1) * len(widths)]
            g = grad_q[:, block].reshape(n_critics, -1, 1)
            scratch = ctx.scratch[g.shape[1]]
            scale = None  # (C, 1, H) or None: the gradient at this layer is g * scale, scale on its columns
            for layer in range(len(weights) - 1, 0, -1):
                h_prev = block_hidden[layer - 1]  # (C, rows, R_(l-1)), rows end in [1, 0, ...]
                grad_w[layer].add_(_scale_rows(th.bmm(g.transpose(1, 2), h_prev), scale))
                width = widths[layer - 1]
                g_prev = scratch[layer - 1]
                if layer == len(weights) - 1:
                    # the output layer: g_(L-1) = (g w_L) * [h_(L-1) > 0] = (g * [h_(L-1) > 0]) diag(w_L). One
                    # pass writes g * [h > 0] (no outer product); w_L scales the small matrices it meets next
                    _relu_backward_(g.expand(-1, -1, width), h_prev[..., :width], out=g_prev)
                    scale = weights[layer][:, :, :width]
                else:
                    th.bmm(g, _scale_rows(weights[layer][:, :, :width], scale), out=g_prev)
                    _relu_backward_(g_prev, h_prev[..., :width])
                    scale = None
                g = g_prev
            # g * scale: (C, rows, H_0), the gradient at the first layer's pre-activation, rows (k, b) of this block
            x_t = inputs[block].flatten(0, 1).t().contiguous()  # (S + A + 1, rows), shared by the critics
            grad_first_t.add_(_scale_columns(th.bmm(x_t.expand(n_critics, -1, -1), g), scale))
            if grad_state_part is not None:  # G = sum_k g_0 per state
                state_sums = g.view(n_critics, -1, n_obs, g.shape[2]).sum(1, dtype=param_dtype)
                grad_state_part.add_(_scale_columns(state_sums, scale))
            if grad_actions is not None:
                da = th.bmm(g, _scale_rows(w_action, scale)).sum(0, dtype=param_dtype)
                grad_actions[block] = da.view(-1, n_obs, action_dim)

        grads = []
        for i in range(n_critics):  # [dW, db, 0] of each layer after the first, on the units of the layer before it
            grads += [grad_first_t[i, :-1].t().contiguous(), grad_first_t[i, -1].clone()]
            for grad, width in zip(grad_w[1:], widths, strict=True):
                grads += [grad[i, :, :width].contiguous(), grad[i, :, width].clone()]
        grad_obs = None
        if grad_state_part is not None:
            w_state = weights[0][:, :, :state_dim].to(param_dtype)
            grad_obs = th.bmm(grad_state_part, w_state).sum(0)
        return grad_obs, grad_actions, None, None, None, None, None, *grads


def validate(options: SpeedOptions) -> None:
    """Refuse a ``critic_block_rows`` that is not None or an integer >= 0."""
    rows = options.critic_block_rows
    if rows is not None and (isinstance(rows, bool) or not isinstance(rows, numbers.Integral) or rows < 0):
        raise ValueError(f"`critic_block_rows` must be an integer >= 0 or None, got {rows!r}.")


def default_block_rows(critic: ContinuousCritic, device_type: str, dtype: th.dtype | None) -> int:
    """``critic_block_rows=None``'s choice: on CPU, blocks of about 2 MiB of fp32 activations per layer
    (2048 rows at 256 units), or 4 MiB of bf16 ones (8192 rows: one block at batch 256 and ``N = 10``;
    in bf16, where each operation costs less, fewer and larger blocks run faster); ``0`` (SB3's forward)
    on other devices, where ``compile`` is the fast path."""
    if device_type != "cpu":
        return 0
    if dtype == th.bfloat16:
        return cache_sized_block_rows(critic, cache_bytes=2**22, dtype=th.bfloat16)
    return cache_sized_block_rows(critic)


class BlockedQValues:
    """An evaluator's ``many_actions_q``: :func:`blocked_q_values` with its workspace kept between steps.

    :param critic: a critic for which :func:`supports_blocked_critic` holds
    :param block_rows: about this many rows per block
    :param dtype: the matmuls' dtype (``None``: the weights')
    """

    def __init__(self, critic: ContinuousCritic, block_rows: int, dtype: th.dtype | None):
        self.critic, self.block_rows, self.dtype = critic, block_rows, dtype
        self.workspace: dict = {}

    def __call__(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return blocked_q_values(self.critic, obs, actions, self.block_rows, self.dtype, self.workspace)


def apply(evaluator: Any, options: SpeedOptions) -> None:
    """Evaluate the critics on many actions block by block, where the critic allows it and the
    options (or, for ``None``, :func:`default_block_rows`) ask for blocks."""
    if not supports_blocked_critic(evaluator.critic):
        return
    dtype = th.bfloat16 if options.use_bf16 else None  # read from the options, not from another mode's effect
    rows = options.critic_block_rows
    if rows is None:
        rows = default_block_rows(evaluator.critic, evaluator.device_type, dtype)
    if rows > 0:
        evaluator.many_actions_q = BlockedQValues(evaluator.critic, rows, dtype)
