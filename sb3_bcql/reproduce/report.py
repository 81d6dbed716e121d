"""The report of the paper's claims, from whatever job results exist: tables, intervals, plots, a verdict per claim.

Scores are D4RL-normalised. Each table gives the mean ± std over seeds per task; the aggregates over tasks and
seeds are the interquartile mean (IQM) and the mean with 95% stratified-bootstrap confidence intervals, as Agarwal et
al. ("Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021) recommend and their ``rliable`` library
computes (computed here with NumPy: rliable's release imports ``arch``, which fails with pandas 3). A
claim "holds"
when the intervals of the two sides do not overlap in its favour, "does not hold" when they do not overlap
against it, and is "not resolved at this scale" when they overlap.
"""

from __future__ import annotations

import json
import pathlib
from collections import defaultdict
from typing import Any

import numpy as np

from sb3_bcql.reproduce.jobs import Scale, jobs

#: bootstrap replications of the confidence intervals
BOOTSTRAP_REPS = 2000
#: an aggregate and its interval: (point, low, high)
Estimate = tuple[float, float, float]


def load_results(scale: Scale, results: pathlib.Path) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """The records of the finished jobs of ``scale`` by job name, and the names of the missing ones."""
    found, missing = {}, []
    for job in jobs(scale):
        path = job.path(results)
        if path.is_file():
            found[job.name] = json.loads(path.read_text())
        else:
            missing.append(job.name)
    return found, missing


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
    estimates = {}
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
        estimates[algo] = {
            name: (points[name], *map(float, np.percentile(values, [2.5, 97.5])))  # type: ignore[misc]
            for name, values in replications.items()
        }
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


def write_report(scale: Scale, results: pathlib.Path) -> pathlib.Path:
    """Write ``<results>/report.md`` (and its plots) from the finished jobs; return its path."""
    records, missing = load_results(scale, results)
    tasks = [f"{env_id}-{level}" for env_id, level in scale.tasks]
    seeds = list(scale.seeds)
    lines = [
        f"# The paper's claims at the `{scale.name}` scale",
        "",
        f"{len(records)} of {len(records) + len(missing)} jobs finished"
        + (f" (missing: {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''})" if missing else "")
        + f". Tasks: {', '.join(tasks)}; seeds {seeds}; {scale.steps} gradient steps per model, nets "
        f"{'x'.join(map(str, scale.net_arch))}, {scale.episodes} evaluation episodes. Scores are D4RL-normalised; "
        f"aggregates are over tasks and seeds, with 95% stratified-bootstrap intervals ({BOOTSTRAP_REPS} "
        "replications).",
        "",
    ]
    claims: list[str] = []
    by_kind: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for record in records.values():
        by_kind[record["experiment"]].append(record)

    # --- Table 1
    lines += ["## Table 1: BCQL against CQL", "", "| task | CQL | BCQL |", "|---|---|---|"]
    main = {(r["variant"], f"{r['env_id']}-{r['level']}", r["seed"]): r["score"] for r in by_kind["main"]}
    for task in tasks:
        cells = [_mean_std([main[(a, task, s)] for s in seeds if (a, task, s) in main]) for a in ("cql", "bcql")]
        lines.append(f"| {task} | {cells[0]} | {cells[1]} |")
    matrices = {
        algo: _matrix({(t, s): v for (a, t, s), v in main.items() if a == algo}, tasks, seeds)
        for algo in ("cql", "bcql")
    }
    if all(m is not None for m in matrices.values()):
        estimates = interval_estimates({algo.upper(): m for algo, m in matrices.items()})  # type: ignore[misc]
        lines += ["", "| aggregate | CQL | BCQL |", "|---|---|---|"]
        for name in ("IQM", "mean"):
            lines.append(f"| {name} | {_interval(estimates['CQL'][name])} | {_interval(estimates['BCQL'][name])} |")
        claims.append(
            f"- **BCQL scores above CQL** (paper Table 1): {verdict(estimates['BCQL']['IQM'], estimates['CQL']['IQM'])}"
            f" (IQM {estimates['BCQL']['IQM'][0]:.1f} against {estimates['CQL']['IQM'][0]:.1f})."
        )
    else:
        claims.append("- **BCQL scores above CQL** (paper Table 1): not judged (jobs missing).")
    lines.append("")

    # --- Table 2
    lines += [
        "## Table 2: beta_G, the boundary states' distance and the reference policy's uncertainty",
        "",
        "| task | beta_G | KL to the data | reference entropy on boundary states | on data states |",
        "|---|---|---|---|---|",
    ]
    monotone, uncertain = [], []
    for task in tasks:
        kls = []
        for beta in scale.betas:
            rows = [
                r["diagnostics"] for r in by_kind["beta"] if f"{r['env_id']}-{r['level']}" == task and r["beta"] == beta
            ]
            if not rows:
                continue
            kl = [row["kl"] for row in rows]
            generated = [row["ref_entropy_generated"] for row in rows]
            data = [row["ref_entropy_data"] for row in rows]
            kls.append(np.mean(kl))
            uncertain.append(np.mean(generated) > np.mean(data))
            lines.append(
                f"| {task} | {beta:g} | {np.mean(kl):.3f} ± {np.std(kl):.3f} | {_mean_std(generated, 3)} | "
                f"{_mean_std(data, 3)} |"
            )
        if len(kls) == len(scale.betas):
            monotone.append(bool(np.all(np.diff(kls) > 0)))
    claims.append(
        "- **A larger beta_G moves the boundary states further from the data** (paper Table 2): "
        + (
            "not judged (jobs missing)."
            if not monotone
            else f"{'holds' if all(monotone) else 'does not hold'} (the KL grows with beta_G on "
            f"{sum(monotone)} of {len(monotone)} tasks)."
        )
    )
    claims.append(
        "- **The reference policy is less certain on boundary states than on data states** (paper Sec. 4.1, Fig. 5): "
        + (
            "not judged (jobs missing)."
            if not uncertain
            else f"{'holds' if all(uncertain) else 'does not hold'} (higher entropy on {sum(uncertain)} of "
            f"{len(uncertain)} task and beta_G pairs)."
        )
    )
    lines.append("")

    # --- Table 3
    lines += ["## Table 3: lambda", "", "| task | " + " | ".join(f"lambda {x:g}" for x in scale.lambdas) + " |"]
    lines.append("|---|" + "---|" * len(scale.lambdas))
    sweep = {(r["lambda"], f"{r['env_id']}-{r['level']}", r["seed"]): r["score"] for r in by_kind["lambda"]}
    for task in tasks:
        cells = [_mean_std([sweep[(x, task, s)] for s in seeds if (x, task, s) in sweep]) for x in scale.lambdas]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lambda_matrices = {
        f"lambda {x:g}": _matrix({(t, s): v for (lam, t, s), v in sweep.items() if lam == x}, tasks, seeds)
        for x in scale.lambdas
    }
    positive = [x for x in scale.lambdas if x > 0]
    if 0.0 in scale.lambdas and positive and all(m is not None for m in lambda_matrices.values()):
        estimates = interval_estimates(lambda_matrices)  # type: ignore[arg-type]
        lines += ["", "| aggregate | " + " | ".join(estimates) + " |", "|---|" + "---|" * len(estimates)]
        for name in ("IQM", "mean"):
            lines.append(f"| {name} | " + " | ".join(_interval(e[name]) for e in estimates.values()) + " |")
        best = max(positive, key=lambda x: estimates[f"lambda {x:g}"]["IQM"][0])
        claims.append(
            f"- **The boundary term helps (lambda > 0 beats lambda = 0)** (paper Table 3): the best lambda, {best:g}, "
            f"against 0: {verdict(estimates[f'lambda {best:g}']['IQM'], estimates['lambda 0']['IQM'])}."
        )
    else:
        claims.append("- **The boundary term helps (lambda > 0 beats lambda = 0)** (paper Table 3): not judged.")
    lines.append("")

    # --- attacks
    lines += _attack_section(by_kind["attacks"], tasks, results, claims)

    lines[4:4] = ["## The claims", "", *claims, ""]  # after the title and the description
    path = results / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _attack_section(
    records: list[dict[str, Any]], tasks: list[str], results: pathlib.Path, claims: list[str]
) -> list[str]:
    try:
        import matplotlib
    except ImportError:
        raise ImportError("The report's plots need matplotlib: pip install 'sb3_bcql[reproduce]'.") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_bcql.common.attacks import sweep_curves

    lines = [
        "## Robustness under observation attacks",
        "",
        "RORL's attacks (one shared attacker, a CQL of its own seed, judges both models), epsilon in dataset "
        "standard deviations.",
        "",
        "| task | attack | epsilon | CQL | BCQL |",
        "|---|---|---|---|---|",
    ]
    if not records:
        claims.append("- **BCQL is more robust than CQL under observation attacks**: not judged (jobs missing).")
        return [*lines, ""]
    differences = []
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        mine = [r["scores"] for r in records if f"{r['env_id']}-{r['level']}" == task]
        if not mine:
            continue
        for attack, points in sweep_curves(list(mine[0]["cql"])).items():
            for model, style in (("cql", "-"), ("bcql", "--")):
                ax.plot(
                    [e for e, _ in points],
                    [np.mean([m[model][name] for m in mine]) for _, name in points],
                    style,
                    marker="o",
                    label=f"{model.upper()} {attack}",
                )
            for epsilon, name in points:
                cql, bcql = ([m[model][name] for m in mine] for model in ("cql", "bcql"))
                lines.append(f"| {task} | {attack} | {epsilon:g} | {_mean_std(cql)} | {_mean_std(bcql)} |")
                if epsilon > 0:
                    differences += [b - c for b, c in zip(bcql, cql)]
        ax.set(title=task, xlabel="epsilon", ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(results / "attacks.png", dpi=100)
    lines += ["", "![normalised score against epsilon](attacks.png)", ""]
    rng = np.random.default_rng(0)
    diffs = np.asarray(differences)
    means = rng.choice(diffs, size=(BOOTSTRAP_REPS, len(diffs))).mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    result = (
        "holds" if low > 0 else "does not hold" if high < 0 else "not resolved at this scale (0 is in the interval)"
    )
    claims.append(
        f"- **BCQL is more robust than CQL under observation attacks** (the paper's motivation, Sec. 1): {result} "
        f"(BCQL - CQL over attacks, epsilon > 0, tasks and seeds: {diffs.mean():+.1f} [{low:+.1f}, {high:+.1f}])."
    )
    return lines
