"""Boundary-state generators: the conditional GAN of the paper's Eq. 4, and a Gaussian-noise baseline.

A generator is a pluggable component of :class:`~sb3_bcql.bcql.bcql.BCQL`, as a policy is of an
SB3 algorithm. Its interface is small:

- ``fit(observations, reference, n_steps, batch_size, logger=None, progress=False) -> dict``:
  train on data states (as the policy sees them, i.e. normalised when the model normalises)
  against the frozen reference policy; return the final diagnostics;
- ``sample(origin_states) -> boundary_states``: one boundary state per origin state, on the
  same device, without gradient;
- it is an ``nn.Module``: its weights are saved and loaded with the model's ``state_dict``.
"""

from __future__ import annotations

import copy
import functools
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger
from torch import nn
from torch.nn import functional as F
from tqdm.auto import tqdm

from sb3_bcql.common.validation import check_choice, check_integer, check_number
from sb3_bcql.cql.policies import sample_squashed_gaussian, stepped_parameters

#: the estimators of a tanh-squashed Gaussian's entropy (:func:`policy_entropy`)
ENTROPY_ESTIMATORS = ("quadrature", "sampled", "spread", "squashed", "gaussian")
#: the estimators whose gradient reaches the policy (and the state) only through the log std
SPREAD_ESTIMATORS = ("spread", "squashed")
#: the forms of BCQL's boundary term (Eq. 6): ``"matched"`` (a hinge on the gap to the reference's entropy at the
#: same state, :func:`matched_entropy_gap`), or the maximisation of one of :data:`ENTROPY_ESTIMATORS`
BOUNDARY_TERMS = ("matched", *ENTROPY_ESTIMATORS)
#: Gauss-Hermite nodes of the ``"squashed"`` estimator: against numerical integration its error is below 2e-3 nats
#: per dimension for log std up to 1, and below 0.1 at SB3's clamp, 2, where the squashed entropy is already
#: several nats below its peak and still falling (``tests/test_bcql.py``)
QUADRATURE_NODES = 32

#: a frozen reference policy as the generator sees it: states → (pre-tanh mean, log std)
ReferenceFn = Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]


@functools.cache
def _hermite_rule(n_nodes: int, dtype: th.dtype, device: th.device) -> tuple[th.Tensor, th.Tensor]:
    """Nodes ``x_k`` and weights ``w_k`` with ``E[f(eps)] ~ sum_k w_k f(x_k)`` for ``eps ~ N(0, 1)``, as tensors
    (made once per dtype and device: the estimator runs at every actor step)."""
    nodes, weights = np.polynomial.hermite.hermgauss(n_nodes)
    as_tensor = functools.partial(th.as_tensor, dtype=dtype, device=device)
    return as_tensor(nodes * math.sqrt(2.0)), as_tensor(weights / math.sqrt(math.pi))


def squashed_entropy(mean: th.Tensor, log_std: th.Tensor, n_nodes: int = QUADRATURE_NODES) -> th.Tensor:
    """The entropy of ``tanh(u)``, ``u ~ N(mean, exp(log_std)^2)`` (diagonal), at each row, ``(batch,)``, by quadrature.

    ``H[tanh(u)] = H[u] + E[sum_d log(1 - tanh(u_d)^2)]``: the pre-tanh Gaussian's entropy plus the expected log
    Jacobian of the squashing, whose expectation over each dimension's Gaussian is computed with ``n_nodes``
    Gauss-Hermite nodes (deterministic, no sampling noise). ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``
    is used for its stability at large ``|u|``. The value never exceeds ``dim * log 2``, the entropy of the uniform
    distribution on ``[-1, 1]^dim``.
    """
    x, w = _hermite_rule(n_nodes, mean.dtype, mean.device)
    u = mean.unsqueeze(-1) + log_std.exp().unsqueeze(-1) * x  # (batch, dim, nodes)
    log_jacobian = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    gaussian = log_std + 0.5 * (1.0 + math.log(2.0 * math.pi))
    return (gaussian + (log_jacobian * w).sum(-1)).sum(-1)


def gaussian_entropy(log_std: th.Tensor) -> th.Tensor:
    """The entropy of a diagonal Gaussian at each row, ``(batch,)``: ``sum(log_std) + dim/2 * log(2 pi e)`` (IQL's
    actor's, and the pre-tanh entropy of a squashed one)."""
    return log_std.sum(-1) + 0.5 * log_std.shape[-1] * (1.0 + math.log(2.0 * math.pi))


def policy_entropy(mean: th.Tensor, log_std: th.Tensor, n_samples: int = 1, estimator: str = "quadrature") -> th.Tensor:
    """Entropy of a tanh-squashed diagonal Gaussian policy at each state, ``(batch,)``.

    :param mean: the pre-tanh means ``(batch, dim)``
    :param log_std: the pre-tanh log standard deviations ``(batch, dim)``
    :param n_samples: actions per state of the sampled estimators (``"sampled"``, ``"spread"``)
    :param estimator: ``"quadrature"``: the entropy of the squashed distribution the agent samples, by quadrature
        (:func:`squashed_entropy`): exact up to 2e-3 nats a dimension, no sampling noise, bounded by
        ``dim * log 2``, with a gradient that reaches both the mean and the spread (the squashed entropy is
        largest at mean 0 and a finite spread). ``"sampled"``: the same quantity estimated as
        ``-mean_m log pi(a_m|s)`` over ``n_samples`` reparameterised actions (the paper's term, read literally for
        continuous actions), with the same gradient up to sampling noise. ``"spread"``: the sampled estimate with
        the mean held fixed (its gradient reaches the policy and the state only through the log std).
        ``"squashed"``: the quadrature with the mean held fixed. The mean is held fixed as a tensor only: a network
        whose mean and log std share a trunk (SB3's actor) still moves its mean. ``"gaussian"``: the closed-form
        entropy of the pre-tanh Gaussian, ``sum(log_std) + dim/2 * log(2 pi e)``; it ignores the squashing and is
        unbounded in the log std (raising it drives the log std to the clamp and the squashed policy to a bimodal
        one whose entropy falls): kept for comparison with earlier runs only
    """
    if estimator == "gaussian":
        return gaussian_entropy(log_std)
    if estimator not in ENTROPY_ESTIMATORS:
        raise ValueError(f"Unknown entropy estimator {estimator!r}; use one of {ENTROPY_ESTIMATORS}.")
    if estimator in SPREAD_ESTIMATORS:
        mean = mean.detach()
    if estimator in ("quadrature", "squashed"):
        return squashed_entropy(mean, log_std)
    _, log_prob = sample_squashed_gaussian(mean, log_std, n_samples)
    return -log_prob.mean(0)


def matched_entropy_gap(
    mean: th.Tensor, log_std: th.Tensor, reference_entropy: th.Tensor, margin: float = 0.0
) -> tuple[th.Tensor, th.Tensor]:
    """The ``"matched"`` boundary term per state: ``relu(H_ref(s) + margin - H_pi(s))`` and ``H_pi(s)``, ``(batch,)``.

    ``H_pi`` is the policy's squashed entropy by quadrature (:func:`squashed_entropy`), its gradient reaching both
    the mean and the log std; ``reference_entropy`` is the frozen reference's at the same states (no gradient is
    taken through it). The gap is zero, and so is its gradient, once the policy is as uncertain as the reference
    plus ``margin``: the term asks the policy to be as uncertain as the reference at boundary states ("it has to be
    uncertain as the reference policy does", paper Sec. 4.3), and no more.
    """
    entropy = squashed_entropy(mean, log_std)
    return F.relu(reference_entropy.detach() + margin - entropy), entropy


def mlp(n_in: int, n_out: int, hidden: list[int], activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), activation()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


def gaussian_kl(generated: th.Tensor, data: th.Tensor, ridge: float = 1e-4) -> float:
    """KL(generated || data) between Gaussians fitted to the two sets of states (full covariance).

    The paper reports a KL divergence between generated and data states (Table 2) without saying how
    it was estimated; this is the moment-matched estimate, exact when both are Gaussian.
    """
    dim = data.shape[1]
    mu_g, mu_d = generated.mean(0), data.mean(0)
    eye = th.eye(dim, dtype=th.float64, device=data.device)
    cov_g = th.cov(generated.T.double()).reshape(dim, dim) + ridge * eye
    cov_d = th.cov(data.T.double()).reshape(dim, dim) + ridge * eye
    inv_d = th.linalg.inv(cov_d)
    diff = (mu_d - mu_g).double()
    kl = 0.5 * (th.trace(inv_d @ cov_g) + diff @ inv_d @ diff - dim + th.logdet(cov_d) - th.logdet(cov_g))
    return float(kl)


class BaseBoundaryGenerator(nn.Module):
    """Interface of the boundary-state generators (see the module docstring).

    :param obs_dim: dimension of the (flat) states
    :param seed: seed of the generator's own RNG stream (its noise never touches torch's global RNG,
        so that ``boundary_weight=0`` reproduces CQL exactly)
    """

    def __init__(self, obs_dim: int, seed: int | None = None):
        super().__init__()
        self.obs_dim = obs_dim
        self.seed = seed
        self._rng: th.Generator | None = None
        self.fitted: th.Tensor
        self.register_buffer("fitted", th.zeros((), dtype=th.bool))

    def rng(self, device: th.device) -> th.Generator:
        if self._rng is None or self._rng.device != device:
            self._rng = th.Generator(device=device)
            if self.seed is None:
                self._rng.seed()
            else:
                self._rng.manual_seed(self.seed)
        return self._rng

    def get_extra_state(self) -> dict[str, Any]:
        """The noise stream's position is saved with the weights, so a loaded model continues exactly."""
        if self._rng is None or self._rng.device.type != "cpu":
            return {}
        return {"rng_state": self._rng.get_state()}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        if state.get("rng_state") is not None:
            self.rng(th.device("cpu")).set_state(state["rng_state"].cpu())

    def noise(self, shape: tuple[int, ...], like: th.Tensor) -> th.Tensor:
        return th.randn(shape, generator=self.rng(like.device), device=like.device, dtype=like.dtype)

    def fit(
        self,
        observations: th.Tensor,
        reference: ReferenceFn,
        n_steps: int,
        batch_size: int = 256,
        logger: Logger | None = None,
        progress: bool = False,
    ) -> dict[str, float]:
        raise NotImplementedError

    def sample(self, origin_states: th.Tensor) -> th.Tensor:
        raise NotImplementedError


class GaussianNoiseGenerator(BaseBoundaryGenerator):
    """Ablation baseline: ``s_hat = s + scale * eps``, ``eps ~ N(0, I)``, with nothing learned.

    In normalised observation space ``scale`` is in units of the data's per-dimension std.

    :param obs_dim: dimension of the states
    :param scale: standard deviation of the perturbation
    :param seed: seed of the generator's RNG stream
    """

    def __init__(self, obs_dim: int, scale: float = 0.3, seed: int | None = None):
        super().__init__(obs_dim, seed)
        check_number("scale", scale, low=0.0)
        self.scale = scale

    def fit(self, observations, reference, n_steps, batch_size=256, logger=None, progress=False):
        self.fitted.fill_(True)
        return {}

    @th.no_grad()
    def sample(self, origin_states: th.Tensor) -> th.Tensor:
        return origin_states + self.scale * self.noise(tuple(origin_states.shape), origin_states)


#: paper Table 2's values of beta_G: the grid ``entropy_weight="auto"`` chooses from, smallest first
AUTO_ENTROPY_WEIGHTS = (0.2, 0.4, 0.5, 1.0, 1.5, 2.0)


class BoundaryStateGenerator(BaseBoundaryGenerator):
    """The conditional GAN of the paper's Eq. 4: boundary states near the data where the reference
    policy is uncertain.

    ``s_hat = G(z, s) = s + g([z, s])`` (residual, so it starts at the data), ``z ~ N(0, I)``,
    conditioned on an origin state ``s`` from the dataset; a discriminator ``D`` judges states.
    Each of the ``n_steps`` training steps takes one step of each:

    ``L_D = -E[log D(s)] - E[log(1 - D(s_hat))]``

    ``L_G = -E[log D(s_hat)] - entropy_weight * E[H[pi_pre(.|s_hat)]]``

    The paper prints ``H`` as ``sum pi log pi`` (a negative entropy) in Eq. 4; its text (Sec. 4.2) and
    Eq. 5 mean the true entropy: the generator *raises* the reference policy's entropy. ``pi_pre``
    is frozen; the gradient of its entropy flows into ``s_hat`` only, through the reference's mean and its spread
    (with the default estimator): the generator finds states where the reference's action is near 0 (where the
    squashed distribution is widest) as well as states where its spread is wide.

    :param obs_dim: dimension of the states
    :param entropy_weight: ``beta_G`` of Eq. 4 (paper Table 2 sweeps 0.2 to 2.0; larger means further
        from the data and less confident reference), or ``"auto"``: the paper's rule (Sec. 5.4.1, "the smallest
        possible value for beta_G that still satisfies the low confidence requirement"): the generator is fitted
        with each value of ``auto_grid`` in turn, smallest first, each fit starting from the same initial weights,
        until the reference's mean entropy at the boundary states of a probe of data states exceeds its mean entropy
        at those data states by ``auto_margin`` nats per action dimension; that fit is kept (the largest value's,
        with a warning, where none meets the rule). The value chosen is :attr:`chosen_entropy_weight`, saved with
        the weights; each candidate's figures are in :attr:`auto_history` and logged as ``generator/auto_*``
    :param noise_dim: dimension of ``z``
    :param net_arch: hidden layers of the generator and of the discriminator
    :param learning_rate: learning rate of both (Adam, PyTorch's fused implementation)
    :param entropy_estimator: the estimator of the reference's entropy in Eq. 4 (:func:`policy_entropy`):
        ``"quadrature"`` (default: the squashed distribution's entropy, exact, gradient through the mean and the
        spread), ``"sampled"`` (the same by reparameterised samples), ``"spread"`` / ``"squashed"`` (the mean held
        fixed: the generator then ignores where the reference's mean lies, and finds states where the reference is
        *more* certain than on data where its spread is not what makes it uncertain) or ``"gaussian"`` (pre-tanh,
        unbounded). It does not follow BCQL's ``boundary_entropy_estimator``: Eq. 4 asks for the reference's true
        entropy whatever the actor's term
    :param entropy_samples: actions per state of the sampled estimators
    :param auto_grid: the candidate values of ``entropy_weight="auto"``, tried in increasing order
    :param auto_margin: the "low confidence" requirement of ``entropy_weight="auto"``, in nats per action dimension
    :param auto_probe_states: data states the requirement is checked on (drawn once, with the generator's stream)
    :param seed: seed of the generator's noise stream
    """

    def __init__(
        self,
        obs_dim: int,
        entropy_weight: float | str = 1.0,
        noise_dim: int | None = None,
        net_arch: list[int] | None = None,
        learning_rate: float = 1e-4,
        entropy_estimator: str = "quadrature",
        entropy_samples: int = 4,
        auto_grid: tuple[float, ...] | list[float] = AUTO_ENTROPY_WEIGHTS,
        auto_margin: float = 0.1,
        auto_probe_states: int = 2048,
        seed: int | None = None,
    ):
        super().__init__(obs_dim, seed)
        check_entropy_weight("entropy_weight (beta_G)", entropy_weight)
        check_integer("noise_dim", noise_dim, allow_none=True)
        check_number("learning_rate", learning_rate, low=0.0, low_open=True)
        check_choice("entropy_estimator", entropy_estimator, ENTROPY_ESTIMATORS)
        check_integer("entropy_samples", entropy_samples)
        if not isinstance(auto_grid, (tuple, list)) or not auto_grid:
            raise ValueError(f"`auto_grid` must be a non-empty list of values of beta_G, got {auto_grid!r}.")
        for value in auto_grid:
            check_number("auto_grid (each value of beta_G)", value, low=0.0)
        check_number("auto_margin", auto_margin)
        check_integer("auto_probe_states", auto_probe_states)
        if net_arch is not None:
            for width in net_arch:
                check_integer("net_arch (each layer's width)", width)
        self.entropy_weight = entropy_weight
        self.noise_dim = noise_dim or obs_dim
        hidden = net_arch or [256, 256]
        self.entropy_estimator = entropy_estimator
        self.entropy_samples = entropy_samples
        self.auto_grid = tuple(sorted(float(value) for value in auto_grid))
        self.auto_margin = float(auto_margin)
        self.auto_probe_states = auto_probe_states
        self.learning_rate = learning_rate
        self.generator = mlp(self.noise_dim + obs_dim, obs_dim, hidden)
        output_layer = self.generator[-1]
        assert isinstance(output_layer, nn.Linear)
        nn.init.zeros_(output_layer.weight)  # G starts as the identity on s
        nn.init.zeros_(output_layer.bias)
        self.discriminator = mlp(obs_dim, 1, hidden)
        #: the diagnostics along the last fit (see :meth:`fit`)
        self.fit_history: list[dict[str, Any]] = []
        #: per candidate of ``entropy_weight="auto"``: its value and the reference's entropy on the probe
        self.auto_history: list[dict[str, float]] = []
        #: the beta_G the generator was fitted with (``None`` before a fit); saved with the weights
        self.chosen_entropy_weight: float | None = None
        # PyTorch's fused Adam, as CQL's optimisers (the same update up to float rounding, fewer kernels)
        self.generator_optimizer = th.optim.Adam(self.generator.parameters(), lr=learning_rate, fused=True)
        self.discriminator_optimizer = th.optim.Adam(self.discriminator.parameters(), lr=learning_rate, fused=True)

    def get_extra_state(self) -> dict[str, Any]:
        return {**super().get_extra_state(), "chosen_entropy_weight": self.chosen_entropy_weight}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        super().set_extra_state(state)
        self.chosen_entropy_weight = state.get("chosen_entropy_weight")

    def _generate(self, origin_states: th.Tensor) -> th.Tensor:
        z = self.noise((origin_states.shape[0], self.noise_dim), origin_states)
        return origin_states + self.generator(th.cat([z, origin_states], dim=1))

    @th.no_grad()
    def sample(self, origin_states: th.Tensor) -> th.Tensor:
        return self._generate(origin_states)

    def discriminator_logits(self, states: th.Tensor) -> th.Tensor:
        return self.discriminator(states).squeeze(-1)

    def fit(
        self,
        observations: th.Tensor,
        reference: ReferenceFn,
        n_steps: int,
        batch_size: int = 256,
        logger: Logger | None = None,
        progress: bool = False,
        log_interval: int = 500,
    ) -> dict[str, Any]:
        """Algorithm 1, line 1: ``n_steps`` alternating steps of ``D`` and ``G`` on data states (per candidate
        value of beta_G where ``entropy_weight="auto"``).

        :param observations: data states ``(n, obs_dim)``, as the policy sees them
        :param reference: the frozen reference policy, states → (pre-tanh mean, log std)
        :param n_steps: training steps ``K`` (paper: 5000)
        :param batch_size: origin states per step
        :param logger: an SB3 logger for ``generator/*`` metrics (every ``log_interval`` steps): the losses, the
            discriminator's accuracy, the boundary states' mean distance to their origin states and their Gaussian
            KL to the data batch, so that a collapse of the generator shows along the fit
        :param progress: show a progress bar

        The diagnostics of every ``log_interval`` steps stay in :attr:`fit_history` (a list of dicts, not saved with
        the model), so that how many steps a fit needs can be read off its course.
        """

        def fit_with(entropy_weight: float) -> dict[str, Any]:
            return self._fit_with(entropy_weight, observations, reference, n_steps, batch_size, logger, progress,
                                  log_interval)  # fmt: skip

        if self.entropy_weight != "auto":
            self.auto_history = []
            stats = fit_with(float(self.entropy_weight))
            self.chosen_entropy_weight = float(self.entropy_weight)
        else:
            stats = self._fit_auto(observations, reference, fit_with, logger)
        self.fitted.fill_(True)
        return stats

    def _fit_auto(
        self,
        observations: th.Tensor,
        reference: ReferenceFn,
        fit_with: Callable[[float], dict[str, Any]],
        logger: Logger | None,
    ) -> dict[str, Any]:
        """``entropy_weight="auto"``: a fit (``fit_with(beta_G)``) per value of :attr:`auto_grid`, smallest first,
        each from the same weights, until one meets the low-confidence requirement (see the class docstring)."""
        rng = self.rng(observations.device)
        probe = observations[th.randint(observations.shape[0], (self.auto_probe_states,), generator=rng,
                                        device=observations.device)]  # fmt: skip
        with th.no_grad():
            mean, log_std = reference(probe)
            data_entropy = float(squashed_entropy(mean, log_std).mean())
        required = data_entropy + self.auto_margin * mean.shape[-1]
        trained: list[Any] = [self.generator, self.discriminator, self.generator_optimizer,
                              self.discriminator_optimizer]  # fmt: skip
        initial = copy.deepcopy([part.state_dict() for part in trained])
        self.auto_history = []
        stats: dict[str, Any] = {}
        for index, beta in enumerate(self.auto_grid):
            if index:  # every candidate starts from the same weights
                for part, state in zip(trained, copy.deepcopy(initial)):
                    part.load_state_dict(state)
            stats = fit_with(beta)
            with th.no_grad():
                generated_entropy = float(squashed_entropy(*reference(self._generate(probe))).mean())
            met = generated_entropy >= required
            self.auto_history.append(
                {"entropy_weight": beta, "ref_entropy_generated": generated_entropy, "ref_entropy_data": data_entropy,
                 "required": required, "met": float(met)}
            )  # fmt: skip
            if logger is not None:
                for key, value in self.auto_history[-1].items():
                    logger.record(f"generator/auto_{key}", value)
                logger.dump(step=index)
            if met:
                break
        else:
            warnings.warn(
                f"entropy_weight='auto': no beta_G of {list(self.auto_grid)} raised the reference's entropy at the "
                f"boundary states to {required:.3f} nats (its {data_entropy:.3f} at data states plus "
                f"{self.auto_margin:g} per action dimension); the generator keeps the fit of the largest, "
                f"{self.auto_grid[-1]:g}. Widen auto_grid, lower auto_margin or give entropy_weight a value.",
                stacklevel=2,
            )
        self.chosen_entropy_weight = float(self.auto_history[-1]["entropy_weight"])
        return {**stats, "generator/entropy_weight": self.chosen_entropy_weight}

    def _fit_with(
        self,
        entropy_weight: float,
        observations: th.Tensor,
        reference: ReferenceFn,
        n_steps: int,
        batch_size: int,
        logger: Logger | None,
        progress: bool,
        log_interval: int,
    ) -> dict[str, Any]:
        """``n_steps`` steps of ``D`` and ``G`` with ``beta_G = entropy_weight``; the last logged diagnostics."""
        rng = self.rng(observations.device)
        n = observations.shape[0]
        stats: dict[str, Any] = {}
        self.fit_history = []
        for step in tqdm(range(1, n_steps + 1), desc="boundary generator", disable=not progress, mininterval=1.0):
            idx = th.randint(n, (batch_size,), generator=rng, device=observations.device)
            real = observations[idx]
            origin = observations[th.randint(n, (batch_size,), generator=rng, device=observations.device)]
            fake = self._generate(origin)

            # discriminator: L_D = -E[log D(s)] - E[log(1 - D(s_hat))]
            real_logits = self.discriminator_logits(real)
            fake_logits = self.discriminator_logits(fake.detach())
            d_loss = F.binary_cross_entropy_with_logits(
                real_logits, th.ones_like(real_logits)
            ) + F.binary_cross_entropy_with_logits(fake_logits, th.zeros_like(fake_logits))
            self.discriminator_optimizer.zero_grad()
            d_loss.backward()
            self.discriminator_optimizer.step()

            # generator: L_G = -E[log D(s_hat)] - beta_G * E[H[pi_pre(.|s_hat)]]
            mean, log_std = reference(fake)
            entropy = policy_entropy(mean, log_std, self.entropy_samples, self.entropy_estimator)
            gen_logits = self.discriminator_logits(fake)
            adversarial = F.binary_cross_entropy_with_logits(gen_logits, th.ones_like(gen_logits))
            g_loss = adversarial - entropy_weight * entropy.mean()
            self.generator_optimizer.zero_grad()
            g_loss.backward(inputs=stepped_parameters(self.generator_optimizer))  # not into D: unused there
            self.generator_optimizer.step()

            if step % log_interval == 0 or step == n_steps:
                with th.no_grad():
                    accuracy = 0.5 * ((real_logits > 0).float().mean() + (fake_logits < 0).float().mean())
                    distance = (fake - origin).norm(dim=1).mean()
                stats = {
                    "generator/discriminator_loss": d_loss.item(),
                    "generator/generator_loss": g_loss.item(),
                    "generator/adversarial_loss": adversarial.item(),
                    "generator/ref_entropy_generated": entropy.mean().item(),
                    "generator/discriminator_accuracy": accuracy.item(),
                    # how far the boundary states are, and how Gaussian-like: a collapse shows as a KL blowing up
                    "generator/mean_distance": distance.item(),
                    "generator/kl": gaussian_kl(fake.detach(), real),
                    "generator/entropy_weight": entropy_weight,
                    "generator/step": step,
                }
                self.fit_history.append(stats)
                if logger is not None:
                    for key, value in stats.items():
                        logger.record(key, value)
                    logger.dump(step=step)
        return stats


def check_entropy_weight(name: str, value: Any) -> None:
    """Refuse a beta_G that is neither a number >= 0 nor ``"auto"``."""
    if value == "auto" and isinstance(value, str):
        return
    if isinstance(value, str):
        raise ValueError(f"`{name}` must be a number >= 0 or 'auto', got the string {value!r}.")
    check_number(name, value, low=0.0)
