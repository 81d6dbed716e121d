"""Normalised score under perturbations: the robustness the boundary-state method is meant to buy."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from sb3_bcql.evaluation.attacks import sweep_curves
from sb3_bcql.evaluation.plotting import finish_axes
from sb3_bcql.evaluation.scores import EvaluationResult, evaluate_normalized

#: a perturbation wraps an env (``None``: the unperturbed env)
Perturbation = Callable[[gym.Env], gym.Env] | None


@dataclass
class RobustnessResult:
    """The evaluation of one model under each perturbation, in the order given.

    ``rows`` maps perturbation name → :class:`~sb3_bcql.evaluation.scores.EvaluationResult`.
    """

    rows: dict[str, EvaluationResult] = field(default_factory=dict)

    def table(self) -> list[dict[str, Any]]:
        """One dict per perturbation: name, mean/std normalised score, mean/std return, episodes."""
        return [
            {
                "perturbation": name,
                "normalized_mean": result.mean_normalized,
                "normalized_std": result.std_normalized,
                "return_mean": result.mean_return,
                "return_std": result.std_return,
                "episodes": len(result.returns),
            }
            for name, result in self.rows.items()
        ]

    def to_markdown(self) -> str:
        lines = ["| perturbation | normalised score | return | episodes |", "|---|---|---|---|"]
        for row in self.table():
            score = (
                "n/a"
                if row["normalized_mean"] is None
                else f"{row['normalized_mean']:.1f} ± {row['normalized_std']:.1f}"
            )
            lines.append(
                f"| {row['perturbation']} | {score} | {row['return_mean']:.1f} ± {row['return_std']:.1f} "
                f"| {row['episodes']} |"
            )
        scored = [result for result in self.rows.values() if result.ref_scores is not None]
        if scored:
            ref = scored[0].ref_scores
            assert ref is not None
            low, high = ref
            lines += ["", f"Normalised scores: 0 = return {low:.1f}, 100 = return {high:.1f} ({scored[0].ref_source})."]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


def _env_factory(model: Any, env: str | Callable[[], gym.Env] | None) -> Callable[[], gym.Env]:
    if env is None:
        env = getattr(model, "eval_env_id", None)
        if env is None:
            raise ValueError("The model's dataset records no evaluation env: pass `env=` (an env id or a factory).")
    if isinstance(env, str):
        env_id = env
        return lambda: gym.make(env_id)
    if isinstance(env, gym.Env):
        raise TypeError(
            "`env` must be an env id or a function making a fresh env (each perturbation wraps its own env), "
            f"not an env instance ({env})."
        )
    return env


def evaluate_robustness(
    model: Any,
    env: str | Callable[[], gym.Env] | None,
    perturbations: Mapping[str, Perturbation],
    n_eval_episodes: int = 10,
    seed: int = 0,
    deterministic: bool = True,
    ref_scores: tuple[float, float] | None = None,
) -> RobustnessResult:
    """Evaluate ``model`` on the env under each perturbation: normalised score (mean ± std) per perturbation.

    Every perturbation gets a fresh env, wrapped by the perturbation, then by ``Monitor`` (returns are
    the env's true rewards), reset with the same ``seed``: the rows differ only by the perturbation.

    :param model: a trained model (``predict``); its ``ref_scores`` and ``eval_env_id`` are used when not given
    :param env: an env id, a function returning a fresh env, or ``None`` for the dataset's evaluation env
    :param perturbations: name → a callable wrapping an env (e.g. ``functools.partial(ObservationNoise,
        scale=0.3)``), ``None`` for the unperturbed env; e.g. ``{"none": None, "obs 0.3": ...}``. A callable
        with ``takes_model = True`` (:class:`~sb3_bcql.evaluation.attacks.ObservationAttack`, the sweeps of
        :func:`~sb3_bcql.evaluation.attacks.attack_sweep`) is called with the env and ``model``: it attacks the
        model being evaluated
    :param n_eval_episodes: episodes per perturbation
    :param seed: seed of each evaluation env's first reset (the perturbations' noise follows it)
    :param deterministic: deterministic actions
    :param ref_scores: ``(random return, expert return)`` (default: the model's)
    """
    if not perturbations:
        raise ValueError("`perturbations` is empty: give at least one, e.g. {'none': None}.")
    for name, perturbation in perturbations.items():
        if perturbation is not None and not callable(perturbation):
            raise TypeError(f"Perturbation {name!r} must be a callable wrapping an env, or None; got {perturbation!r}.")
    make_env = _env_factory(model, env)
    result = RobustnessResult()
    for name, perturbation in perturbations.items():
        base = make_env()
        if perturbation is None:
            perturbed = base
        elif getattr(perturbation, "takes_model", False):  # an attack on the evaluated model (ObservationAttack)
            perturbed = perturbation(base, model)  # type: ignore[call-arg]  # typed as the env-only wrappers
        else:
            perturbed = perturbation(base)
        wrapped: gym.Env = Monitor(perturbed)
        wrapped.reset(seed=seed)
        try:
            result.rows[name] = evaluate_normalized(
                model, wrapped, n_eval_episodes=n_eval_episodes, deterministic=deterministic, ref_scores=ref_scores
            )
        finally:
            wrapped.close()
    return result


def plot_robustness(
    results: Mapping[str, RobustnessResult],
    strengths: Mapping[str, float] | None = None,
    output: str | os.PathLike | None = None,
    xlabel: str = "perturbation strength",
    ax: Any = None,
    title: str = "",
):
    """Normalised score vs perturbation strength, one line (mean ± std over episodes) per model.

    :param results: model label → its :class:`RobustnessResult` (same perturbation names for all)
    :param strengths: perturbation name → x value (default: the position of each perturbation)
    :param output: image file to write (``None``: only draw)
    :param ax: a matplotlib axis to draw on (default: a new figure)
    :return: the axis
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, result in results.items():
        names = list(result.rows)
        x = [strengths[name] if strengths is not None else i for i, name in enumerate(names)]
        mean = np.array([result.rows[name].mean_normalized for name in names], dtype=float)
        std = np.array([result.rows[name].std_normalized for name in names], dtype=float)
        ax.errorbar(x, mean, yerr=std, capsize=3, marker="o", label=label)
        if strengths is None:
            ax.set_xticks(range(len(names)), names)
    return finish_axes(ax, xlabel, "normalised score", title, output)


def plot_attack_sweep(
    results: Mapping[str, RobustnessResult],
    output: str | os.PathLike | None = None,
    ax: Any = None,
    title: str = "",
):
    """Normalised score against epsilon, one curve (mean ± std over episodes) per model and attack (RORL's
    figure), from the results of :func:`evaluate_robustness` on an :func:`~sb3_bcql.evaluation.attacks.attack_sweep`.

    :param results: model label → its :class:`RobustnessResult`
    :return: the axis
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, result in results.items():
        for attack, points in sweep_curves(list(result.rows)).items():
            x = [epsilon for epsilon, _ in points]
            mean = np.array([result.rows[name].mean_normalized for _, name in points], dtype=float)
            std = np.array([result.rows[name].std_normalized for _, name in points], dtype=float)
            ax.errorbar(x, mean, yerr=std, capsize=3, marker="o", label=f"{label} {attack}")
    return finish_axes(ax, "epsilon (dataset standard deviations)", "normalised score", title, output)
