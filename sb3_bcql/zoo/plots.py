"""Learning curves of the normalised score against gradient steps, from rl-zoo log folders.

Reads ``<folder>/<algo>/<env>_<n>/evaluations.npz`` (written by ``python -m sb3_bcql.train`` with
``--eval-freq``) and the run's ``config.yml`` (its dataset), groups the runs by algorithm and dataset,
and draws the mean over runs ± one standard deviation. rl_zoo3's own ``all_plots`` reads the same files:
``python -m rl_zoo3.cli all_plots -a cql bcql -e Hopper-v5 -f logs -k normalized_results``.
"""

from __future__ import annotations

import glob
import os
import pathlib
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_bcql.evaluation.plotting import finish_axes
from sb3_bcql.zoo.safe_config import UnsafeConfigError, load_yaml


@dataclass
class Curve:
    """The evaluations of the runs of one algorithm on one dataset.

    :param timesteps: gradient steps of the evaluations (those all runs reached)
    :param scores: ``(n_runs, n_evals)`` mean score of each evaluation of each run
    """

    algo: str
    env_id: str
    dataset: str
    timesteps: np.ndarray
    scores: np.ndarray
    runs: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.algo.upper()} {self.dataset}"

    @property
    def final(self) -> tuple[float, float]:
        """Mean and std over runs of the last evaluation."""
        return float(self.scores[:, -1].mean()), float(self.scores[:, -1].std())


class PlotInputError(ValueError):
    """A log folder whose files cannot be plotted: the file and the reason."""


def _run_dataset(run: str, env_id: str) -> str:
    config = pathlib.Path(run) / env_id / "config.yml"
    if not config.is_file():
        return "?"
    try:
        with open(config, "rb") as file:
            saved = load_yaml(file)  # rl_zoo3's tags (an OrderedDict), and no other
    except (OSError, UnsafeConfigError) as error:
        raise PlotInputError(f"{config} cannot be read: {error}") from None
    if not isinstance(saved, dict):
        raise PlotInputError(f"{config} is not a mapping of hyperparameters (it holds a {type(saved).__name__}).")
    return str(saved.get("dataset", "?"))


def _read_evaluations(path: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The evaluation timesteps and mean score of each evaluation in ``path`` (an ``evaluations.npz``), checked:
    one-dimensional increasing timesteps, ``(n_evals, n_episodes)`` finite values of ``key``."""
    try:
        with np.load(path, allow_pickle=False) as log:
            if key not in log or "timesteps" not in log:
                wanted = key if "timesteps" in log else "timesteps"
                raise PlotInputError(f"{path} has no '{wanted}' (it has {', '.join(log.files) or 'nothing'}).")
            timesteps, values = np.asarray(log["timesteps"]), np.asarray(log[key])
    except PlotInputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise PlotInputError(f"{path} cannot be read as rl_zoo3's evaluations.npz ({error}).") from None
    if timesteps.ndim != 1 or values.ndim != 2 or len(values) != len(timesteps) or not values.shape[1]:
        raise PlotInputError(
            f"{path}: 'timesteps' must be one value per evaluation and '{key}' (evaluations, episodes >= 1), got "
            f"shapes {timesteps.shape} and {values.shape}."
        )
    if not (np.issubdtype(timesteps.dtype, np.number) and np.issubdtype(values.dtype, np.number)):
        raise PlotInputError(f"{path}: 'timesteps' and '{key}' must hold numbers.")
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(timesteps))):
        raise PlotInputError(f"{path}: '{key}' or 'timesteps' holds NaN or inf: that run cannot be averaged.")
    if np.any(np.diff(timesteps) <= 0):
        raise PlotInputError(f"{path}: 'timesteps' do not increase: the file is not one run's evaluations.")
    return timesteps, values.astype(np.float64).mean(axis=1)


def collect_curves(folder: str, algos: list[str], env_id: str, key: str = "normalized_results") -> list[Curve]:
    """The curves of ``algos`` on ``env_id`` under an rl-zoo log ``folder``, one per (algo, dataset).

    Runs of one curve are averaged evaluation by evaluation, so they must have been evaluated at the same
    timesteps (as far as the shortest run goes): runs evaluated elsewhere (another ``--eval-freq``) are refused,
    named, rather than averaged as if they were at the same steps.

    :param key: the array of ``evaluations.npz`` to plot (``"results"`` for raw returns)
    :raises PlotInputError: a file that cannot be read or plotted, or runs evaluated at different timesteps
    """
    env_name = env_id.replace("/", "-")
    curves = []
    for algo in algos:
        groups: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
        for run in sorted(glob.glob(os.path.join(glob.escape(folder), algo, f"{glob.escape(env_name)}_[0-9]*"))):
            path = os.path.join(run, "evaluations.npz")
            if not os.path.isfile(path):
                continue
            timesteps, scores = _read_evaluations(path, key)
            if len(timesteps) == 0:
                continue
            groups.setdefault(_run_dataset(run, env_name), []).append((run, timesteps, scores))
        for dataset, runs in sorted(groups.items()):
            n_evals = min(len(t) for _, t, _ in runs)
            first_run, first_steps, _ = runs[0]
            for run, steps, _ in runs[1:]:
                if not np.array_equal(steps[:n_evals], first_steps[:n_evals]):
                    raise PlotInputError(
                        f"{run} was evaluated at timesteps {steps[:4].tolist()}..., {first_run} at "
                        f"{first_steps[:4].tolist()}...: runs of one curve must be evaluated at the same steps (the "
                        "same --eval-freq). Plot them apart (-f with one of them), or rerun one."
                    )
            curves.append(
                Curve(
                    algo=algo,
                    env_id=env_id,
                    dataset=dataset,
                    timesteps=first_steps[:n_evals],
                    scores=np.stack([scores[:n_evals] for _, _, scores in runs]),
                    runs=[run for run, _, _ in runs],
                )
            )
    return curves


def plot_curves(
    curves: list[Curve],
    output: str | os.PathLike | None = None,
    title: str = "",
    ylabel: str = "normalised score",
    ax: Any = None,
):
    """Draw the curves (mean ± std over runs) against gradient steps.

    :param output: image file to write (any format matplotlib writes; ``None``: only draw)
    :param ax: a matplotlib axis to draw on (default: a new figure)
    :return: the axis
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0))
    for curve in curves:
        mean, std = curve.scores.mean(axis=0), curve.scores.std(axis=0)
        ax.plot(curve.timesteps, mean, marker="o", label=f"{curve.label} ({len(curve.runs)} runs)")
        ax.fill_between(curve.timesteps, mean - std, mean + std, alpha=0.2)
    return finish_axes(ax, "gradient steps", ylabel, title, output)
