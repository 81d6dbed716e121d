"""The critics on many actions per state, block by block, with a hand-written backward.

CQL's critic loss evaluates every critic on ``1 + 3N`` actions per state: ``(1 + 3N) * B`` rows,
7936 at batch 256 and ``N = 10``. Under autograd every hidden layer then makes an 8 MB
activation that goes through memory for the matmul, again for the ReLU, again for the ReLU's
backward and again for the bias gradient. On a 2-core CPU that traffic costs about as much as
the matmuls (``benchmarks/profile_cql_step.py``). Here the rows are taken a few samples at a time,
a block small enough to stay in the core's cache, and the bias add, the ReLU and its backward run
on data the matmul has just written.

Two more savings use the structure of SB3's critic ``Q(s, a) = MLP([s, a])``:

- in fp32 the first layer's state part ``W_s s + b`` is computed once per state, not once per
  (state, action) row;
- the first layer's weight and bias gradients come from one matmul per block with the rows'
  inputs ``[s, a, 1]``, and the input gradient (the data and sampled actions need none) is skipped.

In bf16 on a CPU every layer's matmul, bias and ReLU run as one oneDNN kernel (the op that
``torch.compile`` emits for ``relu(linear(x))``), the first layer on the rows' ``[s, a, 1]``:
there a separate elementwise bf16 pass over a block costs about as much as its matmul.

The values and gradients are those of SB3's ``ContinuousCritic.forward`` under autograd, up to
float rounding (``tests/test_blocked_critic.py``).
"""

from __future__ import annotations

import functools

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn


def supports_blocked_critic(critic: nn.Module) -> bool:
    """Whether ``critic`` is one this module computes: SB3's ``ContinuousCritic`` with flattened
    observations and Q-networks of ``Linear``, ``ReLU``, ..., ``Linear(., 1)`` (at least one hidden
    layer). Other critics (another activation, a CNN) take SB3's forward."""
    if not isinstance(critic, ContinuousCritic) or type(critic.features_extractor) is not FlattenExtractor:
        return False
    for q_net in critic.q_networks:
        layers = list(q_net)
        if len(layers) < 3 or len(layers) % 2 == 0 or layers[-1].out_features != 1:
            return False
        for i, layer in enumerate(layers):
            expected = nn.Linear if i % 2 == 0 else nn.ReLU
            if type(layer) is not expected or (expected is nn.Linear and layer.bias is None):
                return False
    return True


def cache_sized_block_rows(critic: ContinuousCritic, cache_bytes: int = 2**21, dtype: th.dtype = th.float32) -> int:
    """Rows per block such that one layer's activations of a block in ``dtype`` take about
    ``cache_bytes`` (2 MiB, a core's L2 cache here): in fp32 2048 rows at 256 units, 8192 at 64; in
    bf16 twice as many. Measured on HalfCheetah shapes, 1024 to 4096 fp32 rows ran alike at 256 units
    and one block of all 7936 rows 15% slower; at 64 units one block was the fastest."""
    widest = max(layer.out_features for q_net in critic.q_networks for layer in list(q_net)[:-1:2])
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
        Weight gradients are accumulated in the weights' dtype
    :param workspace: a dict kept by the caller between calls (unused by the fused bf16 kernels,
        which allocate their outputs): the activations are written into the
        tensors it holds instead of freshly allocated ones (a fresh 8 MB tensor costs the kernel's
        page faults and zeroing on first touch, several percent of the step here). Writing into a
        buffer still saved for an earlier call's backward bumps its version counter, so that
        backward then raises instead of using overwritten values
    :return: ``(n_critics, K, B)`` Q-values in the weights' dtype
    """
    obs = obs.reshape(obs.shape[0], -1)
    block_samples = max(1, block_rows // obs.shape[0])
    compute_dtype = dtype or critic.q_networks[0][0].weight.dtype
    first_inputs = first_layer_inputs(obs.detach(), actions.detach(), compute_dtype)  # for every critic
    fused = compute_dtype == th.bfloat16 and fused_linear_relu_available(obs.device)  # no workspace then
    values = []
    for index, q_net in enumerate(critic.q_networks):
        linears = list(q_net)[::2]  # a list slice: slicing the Sequential would build a new module each step
        hidden = None  # the fused kernels allocate their outputs
        if not fused:
            shapes = [(actions.shape[0], actions.shape[1], layer.out_features) for layer in linears[:-1]]
            hidden = _buffers(workspace, index, shapes, compute_dtype, actions.device)
        params = [p for layer in linears for p in (layer.weight, layer.bias)]
        values.append(_BlockedMLPQ.apply(obs, actions, first_inputs, block_samples, dtype, hidden, *params))
    return th.stack(values)


def first_layer_inputs(obs: th.Tensor, actions: th.Tensor, dtype: th.dtype) -> th.Tensor:
    """``[s_b, a_kb, 1]`` for every row ``(k, b)``, shape ``(K, B, S + A + 1)``: one matmul with a
    block's rows gives the first layer's weight and bias gradients together."""
    n_samples, n_obs, _ = actions.shape
    ones = actions.new_ones(n_samples, n_obs, 1, dtype=dtype)
    return th.cat([obs.to(dtype).expand(n_samples, -1, -1), actions.to(dtype), ones], dim=2)


def _buffers(
    workspace: dict | None, index: int, shapes: list[tuple[int, ...]], dtype: th.dtype, device: th.device
) -> list[th.Tensor]:
    """The hidden activations' storage of Q-network ``index``: from ``workspace`` when it fits."""
    key = (index, dtype, device)
    buffers = None if workspace is None else workspace.get(key)
    if buffers is None or [tuple(b.shape) for b in buffers] != shapes:
        buffers = [th.empty(shape, dtype=dtype, device=device) for shape in shapes]
        if workspace is not None:
            workspace[key] = buffers
    return buffers


def fused_linear_relu_available(device: th.device) -> bool:
    """Whether oneDNN's fused ``relu(x W^T + b)`` (PyTorch's ``mkldnn::_linear_pointwise``, the op
    ``torch.compile`` itself emits on CPU) runs on ``device``: a CPU build with oneDNN whose op takes
    the arguments used here and gives the right values (checked once, on a tiny bf16 input: the op is
    private to PyTorch and may change)."""
    return device.type == "cpu" and _fused_linear_relu_works()


@functools.cache
def _fused_linear_relu_works() -> bool:
    if not (th.backends.mkldnn.is_available() and hasattr(th.ops.mkldnn, "_linear_pointwise")):
        return False
    x = th.tensor([[1.0, -2.0], [0.5, 3.0]], dtype=th.bfloat16)
    weight = th.tensor([[1.0, 1.0], [2.0, -1.0], [-1.0, 0.0]], dtype=th.bfloat16)
    bias = th.tensor([0.5, 0.0, -1.0], dtype=th.bfloat16)
    try:
        out = _linear_relu(x, weight, bias)
    except (RuntimeError, TypeError):
        return False
    return out.shape == (2, 3) and th.equal(out, th.relu(x.float() @ weight.float().t() + bias.float()).to(out.dtype))


def _linear_relu(x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None) -> th.Tensor:
    """``relu(x @ weight.T + bias)`` in one oneDNN kernel (see :func:`fused_linear_relu_available`)."""
    return th.ops.mkldnn._linear_pointwise(x, weight, bias, "relu", [None], "")


class _BlockedMLPQ(th.autograd.Function):
    """One Q-network ``Linear, ReLU, ..., Linear(., 1)`` on ``[s_b, a_kb]`` for all ``k, b``.

    ``hidden``: the workspace tensors ``(K, B, H_l)`` the activations are written into, or ``None``
    for the fused oneDNN kernels (bf16 on CPU).

    Forward, per block of samples ``k``: ``h_0 = relu(W_a a + (W_s s + b_0))`` (in bf16 on oneDNN
    ``relu([W_s, W_a, b_0] [s, a, 1])``),
    ``h_l = relu(W_l h_(l-1) + b_l)``, ``q = W_L h_(L-1) + b_L``; the ``h_l`` are kept for the
    backward. Backward, per block: ``g_L = dq``; for ``l = L..1``: ``dW_l += g_l^T h_(l-1)``,
    ``db_l += sum g_l``, ``g_(l-1) = (g_l W_l) * [h_(l-1) > 0]``; then
    ``[dW_s, dW_a, db_0] += g_0^T [s, a, 1]``, ``da = g_0 W_a`` and (for ``ds = G W_s``)
    ``G += sum_k g_0`` per state.
    """

    @staticmethod
    def forward(ctx, obs, actions, first_inputs, block_samples, dtype, hidden, *params):  # type: ignore[no-untyped-def, override]
        param_dtype = params[0].dtype
        dtype = dtype or param_dtype
        n_samples, n_obs, _ = actions.shape
        state_dim = obs.shape[1]
        fused = hidden is None
        with th.autocast(obs.device.type, enabled=False):
            weights = [p.to(dtype) for p in params[0::2]]
            biases = [p.to(dtype) for p in params[1::2]]
            q = first_inputs.new_empty(n_samples, n_obs)
            if fused:  # the first layer on the rows' [s, a, 1]: its bias is the weights' last column
                w_first = th.cat([weights[0], biases[0].unsqueeze(1)], dim=1)
            else:
                obs_c, actions_c = obs.to(dtype), actions.to(dtype).contiguous()
                w_state, w_action = weights[0][:, :state_dim], weights[0][:, state_dim:].contiguous()
                state_part = th.addmm(biases[0], obs_c, w_state.t())  # (B, H_0), once per state
            kept = []  # every block's hidden activations, for the backward
            for start in range(0, n_samples, block_samples):
                block = slice(start, start + block_samples)
                if fused:
                    # bf16 on oneDNN: matmul, bias and ReLU in one kernel (an elementwise bf16 pass
                    # costs about as much as the matmul itself here)
                    h = _linear_relu(first_inputs[block].flatten(0, 1), w_first, None)
                    kept.append(h)
                    for layer in range(1, len(weights) - 1):
                        h = _linear_relu(h, weights[layer], biases[layer])
                        kept.append(h)
                else:  # into the caller's workspace
                    h = hidden[0][block]
                    th.mm(actions_c[block].flatten(0, 1), w_action.t(), out=h.flatten(0, 1))
                    h.add_(state_part).relu_()
                    h = h.flatten(0, 1)
                    kept.append(h)
                    for layer in range(1, len(weights) - 1):
                        out = hidden[layer][block].flatten(0, 1)
                        th.mm(h, weights[layer].t(), out=out).add_(biases[layer]).relu_()
                        h = out
                        kept.append(h)
                th.addmm(biases[-1], h, weights[-1].t(), out=q[block].reshape(-1, 1))
        ctx.save_for_backward(obs, actions, first_inputs, *kept, *weights)
        ctx.block_samples, ctx.param_dtype = block_samples, param_dtype
        ctx.n_hidden, ctx.n_kept = len(weights) - 1, len(kept)  # kept: block by block, layer by layer
        return q.to(param_dtype)

    @staticmethod
    def backward(ctx, grad_q):  # type: ignore[no-untyped-def, override]
        obs, actions, inputs, *rest = ctx.saved_tensors
        kept, weights = rest[: ctx.n_kept], rest[ctx.n_kept :]
        param_dtype, dtype = ctx.param_dtype, weights[0].dtype
        n_samples, n_obs, _ = actions.shape
        state_dim = obs.shape[1]
        need_obs, need_actions = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        w_state, w_action = weights[0][:, :state_dim], weights[0][:, state_dim:]

        def zeros(*shape: int) -> th.Tensor:
            return th.zeros(shape, dtype=param_dtype, device=obs.device)

        # layers 1..L; the first layer's gradients are gathered in grad_first_t
        grad_w = [None, *(zeros(*w.shape) for w in weights[1:])]
        grad_b = [None, *(zeros(w.shape[0]) for w in weights[1:])]
        # the first layer's inputs [s, a, 1] by row: one matmul per block gives dW_s, dW_a and db_0
        # (accumulated transposed, (S + A + 1, H): twice as fast as (H, S + A + 1) here)
        grad_first_t = zeros(inputs.shape[2], weights[0].shape[0])
        grad_state_part = zeros(n_obs, w_state.shape[0]) if need_obs else None
        grad_actions = th.empty(actions.shape, dtype=param_dtype, device=obs.device) if need_actions else None
        grad_q = grad_q.to(dtype)
        rows = min(ctx.block_samples, n_samples) * n_obs
        buffers = [inputs.new_empty(rows, w.shape[1]) for w in weights[1:]]
        ones_row = inputs.new_ones(1, rows) if dtype == param_dtype else None  # fp32 bias gradients

        def accumulate(total: th.Tensor, a: th.Tensor, b: th.Tensor) -> None:
            if dtype == param_dtype:
                total.addmm_(a, b)
            else:
                total.add_(a @ b)

        for index, start in enumerate(range(0, n_samples, ctx.block_samples)):
            block = slice(start, start + ctx.block_samples)
            g = grad_q[block].reshape(-1, 1)
            for layer in range(len(weights) - 1, 0, -1):
                h_prev = kept[index * ctx.n_hidden + layer - 1]  # (rows, H_(l-1))
                accumulate(grad_w[layer], g.t(), h_prev)
                if ones_row is not None:  # fp32: a (1, rows) @ g matmul beats g.sum(0) here
                    grad_b[layer].unsqueeze(0).addmm_(ones_row[:, : g.shape[0]], g)
                else:  # bf16: the reverse (bf16 matrix-vector products are slow)
                    grad_b[layer].add_(g.sum(0))
                g_prev = buffers[layer - 1][: h_prev.shape[0]]
                th.mm(g, weights[layer], out=g_prev)
                th.ops.aten.threshold_backward.grad_input(g_prev, h_prev, 0, grad_input=g_prev)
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
        return grad_obs, grad_actions, None, None, None, None, *grads
