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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_bcql.evaluation.plotting import finish_axes
from sb3_bcql.zoo.safe_config import load_yaml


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


def _run_dataset(run: str, env_id: str) -> str:
    config = pathlib.Path(run) / env_id / "config.yml"
    if not config.is_file():
        return "?"
    with open(config) as file:
        saved = load_yaml(file)  # rl_zoo3's tags (an OrderedDict), and no other
    return str(dict(saved).get("dataset", "?"))


def collect_curves(folder: str, algos: list[str], env_id: str, key: str = "normalized_results") -> list[Curve]:
    """The curves of ``algos`` on ``env_id`` under an rl-zoo log ``folder``, one per (algo, dataset).

    :param key: the array of ``evaluations.npz`` to plot (``"results"`` for raw returns)
    """
    env_name = env_id.replace("/", "-")
    curves = []
    for algo in algos:
        groups: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
        for run in sorted(glob.glob(os.path.join(folder, algo, f"{env_name}_[0-9]*"))):
            path = os.path.join(run, "evaluations.npz")
            if not os.path.isfile(path):
                continue
            with np.load(path) as log:
                if key not in log:
                    raise KeyError(f"{path} has no '{key}' (it has {', '.join(log.files)}).")
                timesteps, values = log["timesteps"], np.asarray(log[key], dtype=np.float64)
            if len(timesteps) == 0:
                continue
            groups.setdefault(_run_dataset(run, env_name), []).append((run, timesteps, values.mean(axis=1)))
        for dataset, runs in sorted(groups.items()):
            n_evals = min(len(t) for _, t, _ in runs)
            curves.append(
                Curve(
                    algo=algo,
                    env_id=env_id,
                    dataset=dataset,
                    timesteps=runs[0][1][:n_evals],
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
