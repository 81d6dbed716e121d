"""Adversarial observation attacks: the robustness measure of the offline-RL robustness literature.

What the agent sees is ``obs + delta`` with every ``|delta_i| <= epsilon * std_i`` (an L-infinity ball of
``epsilon`` dataset standard deviations), chosen afresh at each step (RORL, Yang et al., NeurIPS 2022):

- ``"random"``: ``delta`` uniform in the ball;
- ``"action_diff"``: ``delta`` maximising ``||pi(obs + delta) - pi(obs)||^2``, how far the attacked policy's
  (deterministic, scaled) action moves;
- ``"min_q"``: ``delta`` minimising ``min_i Q_i(obs, pi(obs + delta))``, the attacker's critics judging, at the
  true state, the action the fooled policy takes.

The two optimised attacks have RORL's two solvers: ``"first_order"`` (projected gradient steps from a random
start: ``steps`` steps of ``step_size`` times the gradient's sign, clipped to the ball) and ``"zero_order"``
(``samples`` random candidates in the ball, the worst kept). The attacked policy is the model being evaluated;
the critic is the ``attacker``'s (any of the package's algorithms, or an SB3 SAC or TD3: a model whose policy has
an actor and a critic), by default
the evaluated model itself (white-box). Either model's observation normalisation is applied inside the attack:
``delta`` is in raw observation units.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_bcql.common.validation import check_choice, check_integer, check_number

ATTACKS = ("random", "action_diff", "min_q")
SOLVERS = ("first_order", "zero_order")
#: RORL's attack strengths (dataset standard deviations)
DEFAULT_EPSILONS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)


def _networks(model: Any, need_critic: bool) -> Any:
    from sb3_bcql.registry import ALGORITHMS

    if isinstance(getattr(model, "action_space", None), spaces.Discrete):
        raise ValueError(
            f"The attacks are for continuous (Box) actions: they move observations along the gradient of an actor's "
            f"action or a critic's value of it, and this {type(model).__name__} acts on {model.action_space}."
        )
    policy = getattr(model, "policy", None)
    if policy is None or not hasattr(policy, "actor") or (need_critic and not hasattr(policy, "critic")):
        what = "an actor and a critic" if need_critic else "an actor"
        names = ", ".join(entry.name for entry in ALGORITHMS if not entry.discrete)
        raise TypeError(
            f"The attack needs a model whose policy has {what} ({names}, SAC, TD3), got {type(model).__name__}."
        )
    return policy


def _normalize(policy: Any, obs: th.Tensor) -> th.Tensor:
    normalizer = getattr(policy, "obs_normalizer", None)
    return obs if normalizer is None else normalizer(obs)


class AdversarialObservation(gym.ObservationWrapper):
    """The agent sees ``obs + delta``, ``|delta_i| <= epsilon * std_i``, ``delta`` chosen by an attack at each step.

    :param env: the env to wrap (a ``Box`` observation space)
    :param attacker: the model whose critic judges ``"min_q"`` (and whose policy is attacked when ``victim``
        is not given)
    :param epsilon: the radius of the ball, in units of ``std``; ``0`` leaves every observation unchanged
    :param attack: ``"random"``, ``"action_diff"`` or ``"min_q"`` (see the module)
    :param std: per-dimension unit of the ball (e.g. :func:`~sb3_bcql.evaluation.dataset_observation_std`);
        ``None``: absolute
    :param solver: ``"first_order"`` (projected gradient steps) or ``"zero_order"`` (random candidates)
    :param steps: gradient steps of the first-order solver
    :param step_size: size of each gradient step, in units of ``std`` (default ``2.5 * epsilon / steps``)
    :param samples: candidates of the zero-order solver
    :param seed: seed of the attack's random starts and candidates (``reset(seed=...)`` re-seeds it)
    :param victim: the policy attacked, the model being evaluated (default: ``attacker``)
    """

    def __init__(
        self,
        env: gym.Env,
        attacker: Any,
        epsilon: float,
        attack: str = "min_q",
        std: np.ndarray | None = None,
        solver: str = "first_order",
        steps: int = 10,
        step_size: float | None = None,
        samples: int = 50,
        seed: int | None = None,
        victim: Any = None,
    ):
        if not isinstance(env.observation_space, spaces.Box):
            raise TypeError(f"AdversarialObservation needs a Box observation space, not {env.observation_space}.")
        check_number("epsilon", epsilon, low=0.0)
        check_choice("attack", attack, ATTACKS)
        check_choice("solver", solver, SOLVERS)
        check_integer("steps", steps)
        check_integer("samples", samples)
        if step_size is not None:
            check_number("step_size", step_size, low=0.0, low_open=True)
        shape = env.observation_space.shape
        unit = np.ones(shape) if std is None else np.asarray(std, dtype=np.float64)
        if unit.shape != shape or not np.all(np.isfinite(unit)) or np.any(unit < 0):
            raise ValueError(
                f"`std` must be finite, >= 0 and of the observations' shape {shape}, got shape {unit.shape}."
            )
        super().__init__(env)
        self.victim = attacker if victim is None else victim
        self.attacker = attacker
        self._victim_policy = _networks(self.victim, need_critic=False)
        self._attacker_policy = _networks(attacker, need_critic=attack == "min_q")
        self.epsilon, self.attack, self.solver = float(epsilon), attack, solver
        self.steps, self.samples = steps, samples
        self.step_size = 2.5 * self.epsilon / steps if step_size is None else float(step_size)
        self.unit = unit  # the ball's per-dimension unit, raw units
        self.radius = self.epsilon * unit
        self.last_delta = np.zeros(shape)
        self._seed(seed)

    def _seed(self, seed: int | None) -> None:
        self.attack_rng = th.Generator().manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seed(seed)
        return super().reset(seed=seed, options=options)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        if self.epsilon == 0.0:
            self.last_delta = np.zeros_like(self.radius)
            return observation
        delta = self.choose_delta(np.asarray(observation, dtype=np.float64)[None])[0]
        self.last_delta = delta
        return (observation + delta).astype(self.observation_space.dtype)

    # ---------------------------------------------------------------- the attacks
    def _uniform(self, n: int, like: th.Tensor) -> th.Tensor:
        """``n`` points uniform in the ball, ``(n, *obs_shape)``, drawn from the attack's generator."""
        unit = th.rand((n, *like.shape[1:]), generator=self.attack_rng, dtype=th.float64) * 2 - 1
        return (unit * th.as_tensor(self.radius)).to(like.device, like.dtype)

    def _victim_action(self, obs: th.Tensor) -> th.Tensor:
        policy = self._victim_policy
        return policy._predict(_normalize(policy, obs).float(), deterministic=True)

    def objective(self, obs: th.Tensor, delta: th.Tensor) -> th.Tensor:
        """What the attack maximises, per candidate: ``obs`` ``(n, d)`` true states, ``delta`` ``(n, d)``."""
        fooled = self._victim_action(obs + delta)
        if self.attack == "action_diff":
            return ((fooled - self._victim_action(obs).detach()) ** 2).sum(dim=-1)
        critic = self._attacker_policy
        states = _normalize(critic, obs.to(critic.device)).float()
        q_values = th.cat(critic.critic(states, fooled.to(critic.device)), dim=1)
        return -q_values.min(dim=1).values.to(obs.device)

    def choose_delta(self, observations: np.ndarray) -> np.ndarray:
        """The attack's ``delta`` for each of ``observations`` ``(n, d)`` (raw units, within the ball)."""
        device = self._victim_policy.device
        obs = th.as_tensor(observations, dtype=th.float32, device=device)
        radius = th.as_tensor(self.radius, dtype=th.float32, device=device)
        if self.attack == "random":
            return self._uniform(len(obs), obs).cpu().numpy().astype(np.float64)
        if self.solver == "zero_order":
            with th.no_grad():
                candidates = self._uniform(len(obs) * self.samples, obs).reshape(len(obs), self.samples, -1)
                repeated = obs.unsqueeze(1).expand_as(candidates).reshape(-1, obs.shape[-1])
                scores = self.objective(repeated, candidates.reshape(-1, obs.shape[-1])).reshape(len(obs), -1)
                best = candidates[th.arange(len(obs)), scores.argmax(dim=1)]
            return best.cpu().numpy().astype(np.float64)
        delta = self._uniform(len(obs), obs)
        step = th.as_tensor(self.step_size * self.unit, dtype=th.float32, device=device)
        for _ in range(self.steps):
            delta.requires_grad_(True)
            with th.enable_grad():
                (gradient,) = th.autograd.grad(self.objective(obs, delta).sum(), delta)
            delta = th.max(th.min(delta.detach() + step * gradient.sign(), radius), -radius)
        return delta.detach().cpu().numpy().astype(np.float64)


@dataclass
class ObservationAttack:
    """A perturbation for :func:`~sb3_bcql.evaluate_robustness` that attacks the evaluated model: called with
    the env and the model being evaluated, it wraps the env in :class:`AdversarialObservation` with that model
    as the victim (and as the attacker, unless one is given)."""

    attack: str
    epsilon: float
    attacker: Any = None
    std: np.ndarray | None = None
    seed: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    #: read by evaluate_robustness: call with the evaluated model
    takes_model: bool = True

    def __post_init__(self) -> None:
        check_choice("attack", self.attack, ATTACKS)
        check_number("epsilon", self.epsilon, low=0.0)

    def __call__(self, env: gym.Env, model: Any = None) -> gym.Env:
        victim = model if model is not None else self.attacker
        if victim is None:
            raise ValueError("An observation attack needs the evaluated model (evaluate_robustness passes it).")
        attacker = self.attacker if self.attacker is not None else victim
        return AdversarialObservation(
            env, attacker, self.epsilon, self.attack, std=self.std, seed=self.seed, victim=victim, **self.options
        )


def attack_sweep(
    attacks: Sequence[str] = ATTACKS,
    epsilons: Sequence[float] = DEFAULT_EPSILONS,
    attacker: Any = None,
    std: np.ndarray | None = None,
    seed: int | None = None,
    **options: Any,
) -> dict[str, ObservationAttack | None]:
    """RORL's sweep, as perturbations of :func:`~sb3_bcql.evaluate_robustness`: ``"none"`` (epsilon 0) and
    ``"<attack> <epsilon>"`` for every attack and non-zero epsilon.

    :param attacker: the critic's model for every attack (one fixed attacker is the fair comparison of several
        models); ``None``: each evaluated model attacks itself
    :param std: the ball's per-dimension unit (the dataset's observation std)
    :param options: :class:`AdversarialObservation`'s ``solver``, ``steps``, ``step_size``, ``samples``
    """
    sweep: dict[str, ObservationAttack | None] = {"none": None}
    for attack in attacks:
        for epsilon in epsilons:
            if epsilon > 0:
                sweep[f"{attack} {epsilon:g}"] = ObservationAttack(attack, epsilon, attacker, std, seed, dict(options))
    return sweep


def sweep_curves(names: Sequence[str]) -> dict[str, list[tuple[float, str]]]:
    """Attack → ``[(epsilon, perturbation name), ...]`` for the names of :func:`attack_sweep` (``"none"``
    is every attack's epsilon 0)."""
    curves: dict[str, list[tuple[float, str]]] = {}
    parsed = [name.rsplit(" ", 1) for name in names if name != "none"]
    for attack, epsilon in parsed:
        start = [(0.0, "none")] if "none" in names else []
        curves.setdefault(attack, start).append((float(epsilon), f"{attack} {epsilon}"))
    return curves
