"""The sections of the report of the paper's claims: tables, intervals, plots, a verdict per claim.

Scores are D4RL-normalised. Each table gives the mean ± std over seeds per task; the aggregates over tasks and
seeds are the interquartile mean (IQM) and the mean with 95% stratified-bootstrap confidence intervals, as Agarwal et
al. ("Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021) recommend and their ``rliable`` library
computes (computed here with NumPy: rliable's release imports ``arch``, which fails with pandas 3). A claim
"holds" when the intervals of the two sides do not overlap in its favour, "does not hold" when they do not overlap
against it, and is "not resolved at this scale" when they overlap.

Each experiment has a section function, ``(scale, its records, the folder of its plot, the plot's file name)`` →
``(markdown lines, a verdict line per claim)``, named by the experiment's entry of
:data:`~sb3_bcql.reproduce.registry.REGISTRY`; :func:`~sb3_bcql.reproduce.report.write_report` puts them
together, and a benchmark of one experiment writes its section alone.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from sb3_bcql.reproduce.scales import Scale

#: bootstrap replications of the confidence intervals
BOOTSTRAP_REPS = 2000
#: an aggregate and its interval: (point, low, high)
Estimate = tuple[float, float, float]
#: what a section function returns: its markdown lines, and one verdict line per claim
Section = tuple[list[str], list[str]]


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle 50% of all the scores, a quarter cut off at each end (as
    ``scipy.stats.trim_mean(scores, 0.25)``, rliable's ``aggregate_iqm``)."""
    values = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    cut = int(0.25 * len(values))
    return float(values[cut : len(values) - cut].mean())


def interval_estimates(scores: dict[str, np.ndarray], seed: int = 0) -> dict[str, dict[str, Estimate]]:
    """Per algorithm, ``{"IQM": (point, low, high), "mean": (...)}``, with 95% stratified-bootstrap intervals.

    ``scores[algo]`` is ``(n_runs, n_tasks)``. Each replication resamples the runs with replacement within each
    task (the stratified bootstrap of Agarwal et al., 2021, as their ``rliable`` library does).
    """
    rng = np.random.default_rng(seed)
    estimates: dict[str, dict[str, Estimate]] = {}
    for algo, matrix in scores.items():
        matrix = np.asarray(matrix, dtype=np.float64)
        n_runs, n_tasks = matrix.shape
        rows = rng.integers(0, n_runs, size=(BOOTSTRAP_REPS, n_runs, n_tasks))
        resampled = np.take_along_axis(matrix[None].repeat(BOOTSTRAP_REPS, axis=0), rows, axis=1)
        replications = {
            "IQM": np.array([iqm(sample) for sample in resampled]),
            "mean": resampled.mean(axis=(1, 2)),
        }
        points = {"IQM": iqm(matrix), "mean": float(matrix.mean())}
        estimates[algo] = {}
        for name, values in replications.items():
            low, high = np.percentile(values, [2.5, 97.5])
            estimates[algo][name] = (points[name], float(low), float(high))
    return estimates


def verdict(better: Estimate, worse: Estimate) -> str:
    """``better`` and ``worse`` are ``(point, low, high)``: does the first beat the second?"""
    if better[1] > worse[2]:
        return "holds"
    if better[2] < worse[1]:
        return "does not hold"
    return "not resolved at this scale (the intervals overlap)"


def _mean_std(values: list[float], digits: int = 1) -> str:
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}" if values else "n/a"


def _interval(estimate: Estimate) -> str:
    return f"{estimate[0]:.1f} [{estimate[1]:.1f}, {estimate[2]:.1f}]"


def _matrix(by_task_seed: dict[tuple[str, int], float], tasks: list[str], seeds: list[int]) -> np.ndarray | None:
    """``(n_seeds, n_tasks)`` of the scores, or ``None`` where some are missing."""
    if not all((task, seed) in by_task_seed for task in tasks for seed in seeds):
        return None
    return np.array([[by_task_seed[(task, seed)] for task in tasks] for seed in seeds], dtype=np.float64)


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise ImportError("The report's plots need matplotlib: pip install 'sb3_bcql[reproduce]'.") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig: Any, folder: pathlib.Path, name: str, caption: str) -> list[str]:
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    fig.savefig(folder / name, dpi=100)
    _pyplot().close(fig)
    return ["", f"![{caption}]({name})"]


def paired_difference_interval(
    differences: Any, reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> tuple[float, float, float]:
    """The mean of paired ``differences`` (one per task and seed) and its 95% percentile-bootstrap interval:
    ``(mean, low, high)``, over ``reps`` resamples drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    diffs = np.asarray(differences, dtype=np.float64)
    means = rng.choice(diffs, size=(reps, len(diffs))).mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(diffs.mean()), float(low), float(high)


def _difference_claim(claim: str, differences: list[float]) -> str:
    """``claim`` judged by the 95% bootstrap interval of the mean of the paired ``differences`` (BCQL - CQL)."""
    if not differences:
        return f"- **{claim}**: not judged (jobs missing)."
    mean, low, high = paired_difference_interval(differences)
    result = (
        "holds" if low > 0 else "does not hold" if high < 0 else "not resolved at this scale (0 is in the interval)"
    )
    return f"- **{claim}**: {result} (BCQL - CQL: {mean:+.1f} [{low:+.1f}, {high:+.1f}])."


def main_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """Table 1: CQL and BCQL per task, the aggregates with intervals, the learning curves."""
    tasks, seeds = scale.task_names, list(scale.seeds)
    lines = ["## Table 1: BCQL against CQL", "", "| task | CQL | BCQL |", "|---|---|---|"]
    claims = []
    main = {(r["variant"], f"{r['env_id']}-{r['level']}", r["seed"]): r for r in records}
    for task in tasks:
        cells = [
            _mean_std([main[(a, task, s)]["score"] for s in seeds if (a, task, s) in main]) for a in ("cql", "bcql")
        ]
        lines.append(f"| {task} | {cells[0]} | {cells[1]} |")
    matrices = {
        algo: _matrix({(t, s): r["score"] for (a, t, s), r in main.items() if a == algo}, tasks, seeds)
        for algo in ("cql", "bcql")
    }
    if all(m is not None for m in matrices.values()):
        estimates = interval_estimates({algo.upper(): m for algo, m in matrices.items() if m is not None})
        lines += ["", "| aggregate | CQL | BCQL |", "|---|---|---|"]
        for name in ("IQM", "mean"):
            lines.append(f"| {name} | {_interval(estimates['CQL'][name])} | {_interval(estimates['BCQL'][name])} |")
        claims.append(
            f"- **BCQL scores above CQL** (paper Table 1): {verdict(estimates['BCQL']['IQM'], estimates['CQL']['IQM'])}"
            f" (IQM {estimates['BCQL']['IQM'][0]:.1f} against {estimates['CQL']['IQM'][0]:.1f})."
        )
    else:
        claims.append("- **BCQL scores above CQL** (paper Table 1): not judged (jobs missing).")
    if records:
        plt = _pyplot()
        fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.5), squeeze=False)
        for ax, task in zip(axes[0], tasks):
            for algo in ("cql", "bcql"):
                curves = [main[(algo, task, s)]["curve"] for s in seeds if (algo, task, s) in main]
                if not curves or len({len(c) for c in curves}) != 1:
                    continue
                steps = [point[0] for point in curves[0]]
                values = np.array([[point[1] for point in curve] for curve in curves])
                ax.plot(steps, values.mean(0), marker="o", label=algo.upper())
                ax.fill_between(steps, values.mean(0) - values.std(0), values.mean(0) + values.std(0), alpha=0.2)
            ax.set(title=task, xlabel="gradient steps", ylabel="normalised score")
            ax.grid(alpha=0.3)
            ax.legend()
        lines += _save_figure(fig, folder, plot or "learning.png", "normalised score along training, mean ± std")
    return [*lines, ""], claims


def beta_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """Table 2: per task and beta_G, the boundary states' distance to their data states, the Gaussian KL to the
    data and the reference policy's entropy.

    The verdict on "a larger beta_G moves the boundary states further" is read on the mean distance (in the
    model's observation units: dataset standard deviations where it normalises), which stays finite and ordered
    when the generator collapses; the full-covariance Gaussian KL, which blows up then, is kept as a column."""
    lines = [
        "## Table 2: beta_G, the boundary states' distance and the reference policy's uncertainty",
        "",
        "| task | beta_G | mean distance to the data state | KL to the data | reference entropy on boundary states "
        "| on data states |",
        "|---|---|---|---|---|---|",
    ]
    monotone, uncertain = [], []
    for task in scale.task_names:
        distances = []
        for beta in scale.betas:
            rows = [r["diagnostics"] for r in records if f"{r['env_id']}-{r['level']}" == task and r["beta"] == beta]
            if not rows:
                continue
            distance = [row["mean_distance"] for row in rows]
            kl = [row["kl"] for row in rows]
            generated = [row["ref_entropy_generated"] for row in rows]
            data = [row["ref_entropy_data"] for row in rows]
            distances.append(np.mean(distance))
            uncertain.append(np.mean(generated) > np.mean(data))
            lines.append(
                f"| {task} | {beta:g} | {_mean_std(distance, 3)} | {np.mean(kl):.3f} ± {np.std(kl):.3f} | "
                f"{_mean_std(generated, 3)} | {_mean_std(data, 3)} |"
            )
        if len(distances) == len(scale.betas):
            monotone.append(bool(np.all(np.diff(distances) > 0)))
    claims = [
        "- **A larger beta_G moves the boundary states further from the data** (paper Table 2): "
        + (
            "not judged (jobs missing)."
            if not monotone
            else f"{'holds' if all(monotone) else 'does not hold'} (the mean distance to the data state grows with "
            f"beta_G on {sum(monotone)} of {len(monotone)} tasks; the Gaussian KL, which a collapsing generator "
            "makes explode, is a column only)."
        ),
        "- **The reference policy is less certain on boundary states than on data states** (paper Sec. 4.1, Fig. 5): "
        + (
            "not judged (jobs missing)."
            if not uncertain
            else f"{'holds' if all(uncertain) else 'does not hold'} (higher entropy on {sum(uncertain)} of "
            f"{len(uncertain)} task and beta_G pairs)."
        ),
    ]
    return [*lines, ""], claims


def lambda_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """Table 3: BCQL's score per lambda, the aggregates with intervals."""
    tasks, seeds = scale.task_names, list(scale.seeds)
    lines = ["## Table 3: lambda", "", "| task | " + " | ".join(f"lambda {x:g}" for x in scale.lambdas) + " |"]
    lines.append("|---|" + "---|" * len(scale.lambdas))
    sweep = {(r["lambda"], f"{r['env_id']}-{r['level']}", r["seed"]): r["score"] for r in records}
    for task in tasks:
        cells = [_mean_std([sweep[(x, task, s)] for s in seeds if (x, task, s) in sweep]) for x in scale.lambdas]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lambda_matrices = {
        f"lambda {x:g}": _matrix({(t, s): v for (lam, t, s), v in sweep.items() if lam == x}, tasks, seeds)
        for x in scale.lambdas
    }
    positive = [x for x in scale.lambdas if x > 0]
    claim = "- **The boundary term helps (lambda > 0 beats lambda = 0)** (paper Table 3): "
    if 0.0 in scale.lambdas and positive and all(m is not None for m in lambda_matrices.values()):
        estimates = interval_estimates({name: m for name, m in lambda_matrices.items() if m is not None})
        lines += ["", "| aggregate | " + " | ".join(estimates) + " |", "|---|" + "---|" * len(estimates)]
        for name in ("IQM", "mean"):
            lines.append(f"| {name} | " + " | ".join(_interval(e[name]) for e in estimates.values()) + " |")
        best = max(positive, key=lambda x: estimates[f"lambda {x:g}"]["IQM"][0])
        claim += (
            f"the best lambda, {best:g}, against 0: "
            f"{verdict(estimates[f'lambda {best:g}']['IQM'], estimates['lambda 0']['IQM'])}."
        )
    else:
        claim += "not judged (jobs missing)."
    return [*lines, ""], [claim]


def _sweep_section(
    records: list[dict],
    tasks: list[str],
    heading: list[str],
    claim: str,
    folder: pathlib.Path,
    plot: str,
    columns: tuple[str, str],
) -> Section:
    """A perturbation sweep's section: ``heading``, a row (task, kind, strength, CQL, BCQL) per point, the plot,
    and ``claim`` judged on the paired BCQL - CQL differences at strengths above 0; ``columns``: the names of
    the kind and strength columns. The records' perturbation
    names are those of :func:`~sb3_bcql.evaluation.attacks.sweep_curves` (``"none"`` and ``"<kind> <strength>"``)."""
    from sb3_bcql.evaluation.attacks import sweep_curves

    kind_column, xlabel = columns
    lines = [*heading, "", f"| task | {kind_column} | {xlabel} | CQL | BCQL |", "|---|---|---|---|---|"]
    differences: list[float] = []
    if not records:
        return [*lines, ""], [_difference_claim(claim, [])]
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        mine = [r["scores"] for r in records if f"{r['env_id']}-{r['level']}" == task]
        if not mine:
            continue
        for kind, points in sweep_curves(list(mine[0]["cql"])).items():
            for model, style in (("cql", "-"), ("bcql", "--")):
                ax.plot(
                    [strength for strength, _ in points],
                    [np.mean([m[model][label] for m in mine]) for _, label in points],
                    style,
                    marker="o",
                    label=f"{model.upper()} {kind}",
                )
            for strength, label in points:
                cql, bcql = ([m[model][label] for m in mine] for model in ("cql", "bcql"))
                lines.append(f"| {task} | {kind} | {strength:g} | {_mean_std(cql)} | {_mean_std(bcql)} |")
                if strength > 0:
                    differences += [b - c for b, c in zip(bcql, cql)]
        ax.set(title=task, xlabel=xlabel, ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    lines += _save_figure(fig, folder, plot, f"normalised score against {xlabel}")
    return [*lines, ""], [_difference_claim(claim, differences)]


def robustness_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """CQL and BCQL under observation noise, initial-state noise and pushes."""
    heading = [
        "## Robustness under random perturbations",
        "",
        "Observation noise in dataset standard deviations (`obs`), initial `qpos`/`qvel` noise (`init`), random "
        "velocity pushes with probability 0.05 per step (`push`).",
    ]
    claim = "BCQL is more robust than CQL under random perturbations (over kinds, strengths > 0, tasks and seeds)"
    return _sweep_section(
        records, scale.task_names, heading, claim, folder, plot or "robustness.png", ("perturbation", "strength")
    )


def attacks_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """CQL and BCQL under RORL's attacks across epsilon."""
    heading = [
        "## Robustness under observation attacks",
        "",
        "RORL's attacks (one shared attacker, a CQL of its own seed, judges both models), epsilon in dataset "
        "standard deviations.",
    ]
    claim = "BCQL is more robust than CQL under observation attacks (the paper's motivation, Sec. 1; over attacks, "
    claim += "epsilon > 0, tasks and seeds)"
    return _sweep_section(
        records, scale.task_names, heading, claim, folder, plot or "attacks.png", ("attack", "epsilon")
    )
