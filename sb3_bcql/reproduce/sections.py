"""The sections of the report of the paper's claims: tables, intervals, plots, a verdict per claim.

Scores are D4RL-normalised. Each table gives the mean ± std over seeds per task, the std the sample standard
deviation (``ddof=1``); the aggregates over tasks and seeds are the interquartile mean (IQM) and the mean with 95%
stratified-bootstrap confidence intervals, as Agarwal et al. ("Deep RL at the Edge of the Statistical Precipice",
NeurIPS 2021) recommend and their ``rliable`` library computes (computed here with NumPy: rliable's release imports
``arch``, which fails with pandas 3). The aggregates describe; the verdicts are paired. A model of BCQL and the CQL
of the same task and seed share their data, seed and reference, so each claim is judged on the paired differences,
one per (task, seed) pair: it "holds" when the 95% bootstrap interval of their mean (the pairs resampled) lies above
0, "does not hold" when it lies below, and is "not resolved at this scale" when it holds 0; the paired t-test's
interval must agree (with few pairs the percentile bootstrap's interval is too narrow). Robustness is each
model's *drop* from its own unperturbed score, averaged over a sweep's perturbations within a pair before the pairs
are resampled: a model that scores lower everywhere but falls as far is not less robust, and the cells of a sweep
(one pair of models under many perturbations) are not independent samples.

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


def mean_std(values: Any, digits: int = 1) -> str:
    """``mean ± std`` of ``values`` at ``digits`` decimals, the sample standard deviation (``ddof=1``; 0 for a single
    value), as the report's cells write it; ``n/a`` when empty."""
    if not len(values):
        return "n/a"
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return f"{np.mean(values):.{digits}f} ± {std:.{digits}f}"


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


#: the 97.5% quantiles of Student's t for 1 to 30 degrees of freedom
T_QUANTILES = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
    2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t_quantile(df: int) -> float:
    """Student's t 97.5% quantile for ``df`` degrees of freedom: the table up to 30, the Cornish-Fisher expansion
    beyond (within 1e-3 there)."""
    if df <= len(T_QUANTILES):
        return T_QUANTILES[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def paired_t_interval(differences: Any) -> tuple[float, float, float]:
    """The mean of paired ``differences`` and its 95% Student-t interval, ``(mean, low, high)``: the paired t-test's.
    With few pairs the percentile bootstrap's interval is too narrow (it covers less than 95%: the sample's own
    spread stands in for the population's); the t interval is not."""
    diffs = np.asarray(differences, dtype=np.float64)
    mean = float(diffs.mean())
    if len(diffs) < 2:
        return mean, -np.inf, np.inf
    half = t_quantile(len(diffs) - 1) * float(np.std(diffs, ddof=1)) / np.sqrt(len(diffs))
    return mean, mean - half, mean + half


def paired_verdict(differences: Any) -> str:
    """``holds`` / ``does not hold`` / ``not resolved at this scale``: where the 95% intervals of the mean of the
    paired ``differences`` lie against 0, the bootstrap's over the pairs and the paired t-test's; both must agree."""
    _, low, high = paired_difference_interval(differences)
    _, t_low, t_high = paired_t_interval(differences)
    if low > 0 and t_low > 0:
        return "holds"
    if high < 0 and t_high < 0:
        return "does not hold"
    return "not resolved at this scale (0 is in an interval)"


def detectable_effect(differences: Any) -> float:
    """The smallest mean difference a two-sided 5% test with 80% power resolves at the spread and the number of the
    paired ``differences``: ``(1.96 + 0.84) sd / sqrt(n)`` (the normal approximation)."""
    diffs = np.asarray(differences, dtype=np.float64)
    return (1.959964 + 0.841621) * float(np.std(diffs, ddof=1)) / np.sqrt(len(diffs)) if len(diffs) > 1 else np.inf


def _paired_intervals(differences: Any) -> str:
    """The mean of paired ``differences`` with its bootstrap and t intervals, as the claims write it."""
    mean, low, high = paired_difference_interval(differences)
    _, t_low, t_high = paired_t_interval(differences)
    return (
        f"{mean:+.1f} [{low:+.1f}, {high:+.1f}] over {len(differences)} (task, seed) pairs, t interval "
        f"[{t_low:+.1f}, {t_high:+.1f}]"
    )


def _difference_claim(claim: str, differences: Any, name: str = "BCQL", what: str = "CQL", note: str = "") -> str:
    """``claim`` (and ``note`` in brackets after it) judged by the 95% bootstrap interval of the mean of the paired
    ``differences`` (``name`` - ``what``, one per task and seed), with the number of pairs and the smallest effect
    they resolve."""
    claim = f"**{claim}**" + (f" ({note})" if note else "")
    if not len(differences):
        return f"- {claim}: not judged (jobs missing)."
    return (
        f"- {claim}: {paired_verdict(differences)} ({name} - {what}: {_paired_intervals(differences)}; at their "
        f"spread 80% power needs an effect of {detectable_effect(differences):.1f})."
    )


#: the paper's mean gain of BCQL over CQL at its fixed lambda of 1 (its Table 3 average 86.3 against 84.6)
PAPER_FIXED_LAMBDA_GAIN = 1.6


def pairs_to_resolve(differences: Any, effect: float = PAPER_FIXED_LAMBDA_GAIN) -> float:
    """How many paired runs (task and seed) a two-sided 5% test of the mean difference needs to detect ``effect``
    with 80% power, at the spread of the measured paired ``differences``: ``((1.96 + 0.84) sd / effect)^2``
    (the normal approximation)."""
    sd = float(np.std(np.asarray(differences, dtype=np.float64), ddof=1))
    return ((1.959964 + 0.841621) * sd / effect) ** 2


def _variant_label(variant: str, scale: Scale) -> str:
    """``bcql`` → ``BCQL (<the scale's estimator>)``, ``bcql-<e>`` → ``BCQL (<e>)``, ``cql`` → ``CQL``."""
    return "CQL" if variant == "cql" else f"BCQL ({scale.bcql_variants[variant]})"


def main_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """Table 1 at the fixed lambda of 1: CQL and each BCQL per task, the aggregates with intervals, the statistical
    power of the comparison, the mean absolute actions, the learning curves."""
    tasks, seeds = scale.task_names, list(scale.seeds)
    variants = ["cql", *scale.bcql_variants]
    labels = [_variant_label(v, scale) for v in variants]
    table = "| task | " + " | ".join(labels) + " |"
    lines = [
        "## Table 1: BCQL against CQL, lambda = 1 fixed",
        "",
        f"BCQL with lambda 1 and beta_G {scale.beta} on every task; the form of its boundary term in brackets "
        f"(`{scale.estimator}` is the scale's). The paper's own Table 1 is the per-task best lambda: see Table 3.",
        "",
        table,
        "|---|" + "---|" * len(variants),
    ]
    claims = []
    main = {(r["variant"], f"{r['env_id']}-{r['level']}", r["seed"]): r for r in records}
    for task in tasks:
        cells = [mean_std([main[(a, task, s)]["score"] for s in seeds if (a, task, s) in main]) for a in variants]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    matrices = {
        variant: _matrix({(t, s): r["score"] for (a, t, s), r in main.items() if a == variant}, tasks, seeds)
        for variant in variants
    }
    present = {v: m for v, m in matrices.items() if m is not None}
    if "cql" in present and len(present) > 1:
        estimates = interval_estimates(present)
        lines += ["", "| aggregate | " + " | ".join(_variant_label(v, scale) for v in present) + " |"]
        lines.append("|---|" + "---|" * len(present))
        for name in ("IQM", "mean"):
            lines.append(f"| {name} | " + " | ".join(_interval(estimates[v][name]) for v in present) + " |")
        for variant in present:
            if variant == "cql":
                continue
            label = _variant_label(variant, scale)
            claims.append(
                _difference_claim(
                    f"{label} scores above CQL",
                    (present[variant] - present["cql"]).ravel(),
                    label,
                    note=f"paper Table 1, lambda 1; IQM {estimates[variant]['IQM'][0]:.1f} against "
                    f"{estimates['cql']['IQM'][0]:.1f}",
                )
            )
        if "bcql" in present:
            differences = (present["bcql"] - present["cql"]).ravel()
            mean, low, high = paired_difference_interval(differences)
            _, t_low, t_high = paired_t_interval(differences)
            needed = pairs_to_resolve(differences)
            lines += [
                "",
                "Statistical power: the paired differences BCQL - CQL (per task and seed) are "
                f"{mean:+.1f} [{low:+.1f}, {high:+.1f}] (t interval [{t_low:+.1f}, {t_high:+.1f}]) with a standard "
                "deviation of "
                f"{np.std(differences, ddof=1):.1f}. At that spread a "
                f"two-sided 5% test with 80% power needs about {needed:.0f} pairs to resolve the paper's "
                f"{PAPER_FIXED_LAMBDA_GAIN:g}-point gain at a fixed lambda: {needed / len(tasks):.0f} seeds on each of "
                f"these {len(tasks)} tasks (this scale has {len(seeds)}).",
            ]
    else:
        claims.append("- **BCQL scores above CQL** (paper Table 1): not judged (jobs missing).")
    lines += _action_table(scale, main, variants)
    lines += _reference_lines(scale, main)
    if records:
        plt = _pyplot()
        fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.5), squeeze=False)
        for ax, task in zip(axes[0], tasks):
            for variant in variants:
                curves = [main[(variant, task, s)]["curve"] for s in seeds if (variant, task, s) in main]
                if not curves or len({len(c) for c in curves}) != 1:
                    continue
                steps = [point[0] for point in curves[0]]
                values = np.array([[point[1] for point in curve] for curve in curves])
                ax.plot(steps, values.mean(0), marker="o", label=_variant_label(variant, scale))
                ax.fill_between(steps, values.mean(0) - values.std(0), values.mean(0) + values.std(0), alpha=0.2)
            ax.set(title=task, xlabel="gradient steps", ylabel="normalised score")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        lines += _save_figure(fig, folder, plot or "learning.png", "normalised score along training, mean ± std")
    return [*lines, ""], claims


def _reference_lines(scale: Scale, main: dict[tuple[str, str, int], dict]) -> list[str]:
    """The beta_G each task's generators were fitted with (the rule's choice where the scale's is ``"auto"``), and
    what the reference policy ``pi_pre`` is per task: the CQL of the same seed, its score (the CQL column, where it
    trained as long as the main CQL) and its entropy coefficient at the end of its training, the part of its
    uncertainty that is SAC's entropy bonus."""
    parts, chosen = [], []
    for env_id, level in scale.tasks:
        task = f"{env_id}-{level}"
        betas = sorted({r["diagnostics"]["entropy_weight"] for (_, t, _), r in main.items()
                        if t == task and "entropy_weight" in r.get("diagnostics", {})})  # fmt: skip
        if betas:
            chosen.append(f"{task} {', '.join(f'{b:g}' for b in betas)}")
    for env_id, level in scale.tasks:
        task, settings = f"{env_id}-{level}", scale.for_task(env_id, level)
        by_seed = {  # the BCQLs of a seed share their reference
            seed: record["diagnostics"]["ref_ent_coef"]
            for (_, t, seed), record in main.items()
            if t == task and "ref_ent_coef" in record.get("diagnostics", {})
        }
        coefs = list(by_seed.values())
        if not coefs:
            continue
        score = (
            "its score is the CQL column's" if settings.reference_steps == settings.steps else "its score not measured"
        )
        parts.append(f"{task}: {settings.reference_steps} steps, {score}, entropy coefficient {mean_std(coefs, 3)}")
    lines = []
    if chosen:
        lines += ["", "The beta_G the generator was fitted with, per task (over seeds): " + "; ".join(chosen) + "."]
    if parts:
        lines += [
            "",
            "The reference policy pi_pre of each BCQL is the CQL of its seed; its entropy coefficient (SAC's "
            "temperature, learned from 1) at the end of its training, over seeds: " + "; ".join(parts) + ".",
        ]
    return lines


def _action_table(scale: Scale, main: dict[tuple[str, str, int], dict], variants: list[str]) -> list[str]:
    """The mean absolute deterministic action of each model at data states, and of each BCQL at its boundary
    states (an entropy term that pulls the mean toward 0 shrinks them)."""
    if not any("mean_abs_action" in record for record in main.values()):
        return []
    lines = [
        "",
        "Mean absolute action (scaled to [-1, 1]) of the deterministic policy at data states, and of each BCQL at its "
        "boundary states (mean ± std over seeds):",
        "",
        "| task | "
        + " | ".join(f"{_variant_label(v, scale)} at data" for v in variants)
        + " | "
        + " | ".join(f"{_variant_label(v, scale)} at boundary" for v in variants[1:])
        + " |",
        "|---|" + "---|" * (2 * len(variants) - 1),
    ]
    for task in scale.task_names:
        at_data = [
            mean_std([r["mean_abs_action"] for (a, t, _), r in main.items() if a == v and t == task], 3)
            for v in variants
        ]
        at_boundary = [
            mean_std(
                [
                    r["diagnostics"]["policy_abs_action_generated"]
                    for (a, t, _), r in main.items()
                    if a == v and t == task and "policy_abs_action_generated" in r.get("diagnostics", {})
                ],
                3,
            )
            for v in variants[1:]
        ]
        lines.append(f"| {task} | " + " | ".join(at_data + at_boundary) + " |")
    return lines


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
                f"| {task} | {beta:g} | {mean_std(distance, 3)} | {np.mean(kl):.3f} ± {np.std(kl):.3f} | "
                f"{mean_std(generated, 3)} | {mean_std(data, 3)} |"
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
    return [*lines, *_fit_course(scale, records)], claims


#: the generator diagnostics the course of a fit shows, with their column names
FIT_COLUMNS = {
    "generator/discriminator_accuracy": "discriminator accuracy",
    "generator/mean_distance": "mean distance",
    "generator/ref_entropy_generated": "reference entropy on boundary states",
}


def _fit_course(scale: Scale, records: list[dict]) -> list[str]:
    """The generator's diagnostics along its fit at beta_G 1 (Table 2's sweep), mean ± std over seeds: whether a
    smaller K would have given the same boundary states."""
    lines = [
        "",
        "The generator's fit along its K steps (beta_G 1; diagnostics on the training batch, mean ± std over seeds):",
        "",
        "| task | step | " + " | ".join(FIT_COLUMNS.values()) + " |",
        "|---|---|" + "---|" * len(FIT_COLUMNS),
    ]
    rows = 0
    for task in scale.task_names:
        histories = [
            r["fit_history"]
            for r in records
            if f"{r['env_id']}-{r['level']}" == task and r["beta"] == 1.0 and r.get("fit_history")
        ]
        if not histories:
            continue
        steps = sorted(set.intersection(*({int(h["generator/step"]) for h in history} for history in histories)))
        shown = steps[1::2] if len(steps) > 4 else steps  # every second logged point
        for step in shown:
            at = [next(h for h in history if int(h["generator/step"]) == step) for history in histories]
            cells = [mean_std([h[key] for h in at], 3) for key in FIT_COLUMNS]
            lines.append(f"| {task} | {step} | " + " | ".join(cells) + " |")
            rows += 1
    return [*lines, ""] if rows else [""]


def lambda_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """Table 3: BCQL's score per lambda, the aggregates with intervals."""
    tasks, seeds = scale.task_names, list(scale.seeds)
    lines = ["## Table 3: lambda", "", "| task | " + " | ".join(f"lambda {x:g}" for x in scale.lambdas) + " |"]
    lines.append("|---|" + "---|" * len(scale.lambdas))
    sweep = {(r["lambda"], f"{r['env_id']}-{r['level']}", r["seed"]): r["score"] for r in records}
    for task in tasks:
        cells = [mean_std([sweep[(x, task, s)] for s in seeds if (x, task, s) in sweep]) for x in scale.lambdas]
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
        matrices = {x: m for x in scale.lambdas if (m := lambda_matrices[f"lambda {x:g}"]) is not None}
        claim = _difference_claim(
            "The boundary term helps (lambda > 0 beats lambda = 0)",
            (matrices[best] - matrices[0.0]).ravel(),
            f"lambda {best:g}",
            "lambda 0",
            note=f"paper Table 3; the lambda of the best IQM, {best:g}, against 0",
        )
        best_lines, best_claim = _best_lambda_table(tasks, positive, matrices)
        lines += best_lines
        return [*lines, ""], [claim, best_claim]
    claim += "not judged (jobs missing)."
    return [*lines, ""], [claim]


def _best_lambda_table(
    tasks: list[str], positive: list[float], matrices: dict[float, np.ndarray]
) -> tuple[list[str], str]:
    """Table 1 as the paper made it: per task, BCQL at the lambda > 0 of the best mean over seeds, against CQL."""
    best = [max(positive, key=lambda x: float(matrices[x][:, i].mean())) for i in range(len(tasks))]
    chosen = np.stack([matrices[x][:, i] for i, x in enumerate(best)], axis=1)
    cql = matrices[0.0]
    lines = [
        "",
        "### Table 1 the paper's way: the per-task best lambda",
        "",
        f"The paper's Table 1 gives BCQL, task by task, at the best of lambda {', '.join(f'{x:g}' for x in positive)} "
        "(its Table 3). Choosing the best of several after seeing their scores favours BCQL: the same seeds choose "
        "and judge.",
        "",
        "| task | CQL (lambda 0) | best lambda | BCQL at it |",
        "|---|---|---|---|",
    ]
    for i, task in enumerate(tasks):
        lines.append(f"| {task} | {mean_std(list(cql[:, i]))} | {best[i]:g} | {mean_std(list(chosen[:, i]))} |")
    estimates = interval_estimates({"CQL": cql, "BCQL": chosen})
    lines += ["", "| aggregate | CQL | BCQL (per-task best lambda) |", "|---|---|---|"]
    for name in ("IQM", "mean"):
        lines.append(f"| {name} | {_interval(estimates['CQL'][name])} | {_interval(estimates['BCQL'][name])} |")
    claim = _difference_claim(
        "BCQL at the per-task best lambda scores above CQL",
        (chosen - cql).ravel(),
        note=f"paper Table 1 as printed; IQM {estimates['BCQL']['IQM'][0]:.1f} against "
        f"{estimates['CQL']['IQM'][0]:.1f}",
    )
    return lines, claim


def _sweep_section(
    scale: Scale,
    records: list[dict],
    heading: list[str],
    claim: str,
    folder: pathlib.Path,
    plot: str,
    columns: tuple[str, str],
) -> Section:
    """A perturbation sweep's section: ``heading``, a row (task, kind, strength, CQL, each BCQL) per point, the
    plot, a table of each model's unperturbed score and mean drop, and ``claim`` judged for each BCQL on the paired
    differences of the drops (:func:`robustness_drops`), one per task and seed; ``columns``:
    the names of the kind and strength columns. The records' perturbation names are those of
    :func:`~sb3_bcql.evaluation.attacks.sweep_curves` (``"none"`` and ``"<kind> <strength>"``); their models are
    ``cql`` and the variants of :attr:`~sb3_bcql.reproduce.scales.Scale.bcql_variants` they hold."""
    from sb3_bcql.evaluation.attacks import sweep_curves

    tasks = scale.task_names
    models = ["cql", *(v for v in scale.bcql_variants if any(v in r["scores"] for r in records))]
    if len(models) == 1:
        models.append("bcql")
    kind_column, xlabel = columns
    labels = [_variant_label(m, scale) for m in models]
    lines = [*heading, "", f"| task | {kind_column} | {xlabel} | " + " | ".join(labels) + " |"]
    lines.append("|---|---|---|" + "---|" * len(models))
    if not records:
        return [*lines, ""], [_difference_claim(claim, [])]
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        mine = [r["scores"] for r in records if f"{r['env_id']}-{r['level']}" == task]
        if not mine:
            continue
        for kind, points in sweep_curves(list(mine[0]["cql"])).items():
            for model, style in zip(models, ("-", "--", ":", "-.")):
                ax.plot(
                    [strength for strength, _ in points],
                    [np.mean([m[model][label] for m in mine if model in m]) for _, label in points],
                    style,
                    marker="o",
                    label=f"{_variant_label(model, scale)} {kind}",
                )
            for strength, label in points:
                scores = {model: [m[model][label] for m in mine if model in m] for model in models}
                lines.append(
                    f"| {task} | {kind} | {strength:g} | " + " | ".join(mean_std(scores[m]) for m in models) + " |"
                )
        ax.set(title=task, xlabel=xlabel, ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    lines += _save_figure(fig, folder, plot, f"normalised score against {xlabel}")
    drops = [(f"{r['env_id']}-{r['level']}", robustness_drops(r["scores"])) for r in records]
    lines += [
        "",
        "Each model's unperturbed score and its mean drop from it over the sweep's perturbations (mean ± std over "
        "seeds); the claims compare the drops, pair by pair:",
        "",
        "| task | " + " | ".join(f"{label} unperturbed | {label} drop" for label in labels) + " |",
        "|---|" + "---|---|" * len(models),
    ]
    for task in tasks:
        mine = [(r["scores"], d) for r, (t, d) in zip(records, drops) if t == task]
        cells = []
        for model in models:
            cells.append(mean_std([scores[model]["none"] for scores, _ in mine if model in scores]))
            cells.append(mean_std([d[model] for _, d in mine if model in d]))
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    claims = []
    for model in models[1:]:
        label = _variant_label(model, scale)
        differences = [d[model] - d["cql"] for _, d in drops if model in d]
        claims.append(
            _difference_claim(
                claim.replace("BCQL", label, 1),
                differences,
                f"{label} drop",
                "CQL drop",
                note="each model's drop from its own unperturbed score, averaged over the perturbations of a pair",
            )  # fmt: skip
        )
    return [*lines, ""], claims


def robustness_drops(scores: dict[str, dict[str, float]]) -> dict[str, float]:
    """Per model, the mean over a sweep's perturbations (every entry but ``"none"``) of its score there minus its
    unperturbed score (``"none"``): how far it falls, whatever it starts from (0: not at all; below 0: it falls)."""
    return {
        model: float(np.mean([value - row["none"] for name, value in row.items() if name != "none"]))
        for model, row in scores.items()
    }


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
        scale, records, heading, claim, folder, plot or "robustness.png", ("perturbation", "strength")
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
    lines, claims = _sweep_section(scale, records, heading, claim, folder, plot or "attacks.png", ("attack", "epsilon"))
    return [*lines, *_attacked_action_table(scale, records)], claims


def _attacked_action_table(scale: Scale, records: list[dict]) -> list[str]:
    """Each model's mean absolute action at data states and at the states each attack makes of them."""
    rows = [r for r in records if "mean_abs_action" in r]
    if not rows:
        return []
    where = list(rows[0]["mean_abs_action"]["cql"])
    lines = [
        "Mean absolute action (scaled to [-1, 1]) of each deterministic policy at data states and at the states each "
        "attack makes of them at the largest epsilon (mean ± std over seeds):",
        "",
        "| task | model | " + " | ".join(where) + " |",
        "|---|---|" + "---|" * len(where),
    ]
    for task in scale.task_names:
        mine = [r["mean_abs_action"] for r in rows if f"{r['env_id']}-{r['level']}" == task]
        for model in mine[0] if mine else ():
            cells = [mean_std([m[model][w] for m in mine if model in m], 3) for w in where]
            lines.append(f"| {task} | {_variant_label(model, scale)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


#: the diagnostics of the estimator check, with their column names
ESTIMATOR_COLUMNS = {
    "policy_entropy_generated": "H_pi at boundary",
    "ref_entropy_generated": "H_ref at boundary",
    "policy_entropy_excess_generated": "H_pi - H_ref at boundary",
    "policy_entropy_data": "H_pi at data",
    "ref_entropy_data": "H_ref at data",
}
#: how close to the reference's entropy at the boundary states the matched term is to bring the policy, in nats per
#: action dimension, for its claim to hold
MATCHED_TOLERANCE = 0.1


def estimators_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """The estimator check: per task and form of the boundary term, the warm-started BCQL's entropies (squashed, by
    quadrature) at the boundary states and at data states against the reference's, the change of its actions at
    data states from the CQL it started from, and its score."""
    lines = [
        "## The estimator check: what each boundary term does to a trained CQL",
        "",
        f"Each BCQL starts from the weights of the CQL of its seed (its reference too) and trains {scale.check_steps} "
        "steps with the term named; entropies in nats (the squashed distribution's, by quadrature), action change = "
        "mean |a - a_CQL| of the deterministic actions at data states (scaled to [-1, 1]); mean ± std over seeds.",
        "",
        "| task | term | " + " | ".join(ESTIMATOR_COLUMNS.values()) + " | action change | score | CQL's score |",
        "|---|---|" + "---|" * (len(ESTIMATOR_COLUMNS) + 3),
    ]
    excess: dict[str, list[float]] = {}
    for env_id, level in scale.tasks:
        task = f"{env_id}-{level}"
        dims = _action_dims(env_id)
        for estimator in scale.checked_estimators:
            rows = [r for r in records if f"{r['env_id']}-{r['level']}" == task and r["estimator"] == estimator]
            if not rows:
                continue
            cells = [mean_std([r["diagnostics"][key] for r in rows], 3) for key in ESTIMATOR_COLUMNS]
            cells += [mean_std([r["action_change"] for r in rows], 3), mean_std([r["score"] for r in rows])]
            cells.append(mean_std([r["reference_score"] for r in rows]))
            lines.append(f"| {task} | `{estimator}` | " + " | ".join(cells) + " |")
            excess.setdefault(estimator, []).extend(
                r["diagnostics"]["policy_entropy_excess_generated"] / dims for r in rows
            )
    claims = []
    if "matched" in excess:
        within = [abs(x) <= MATCHED_TOLERANCE for x in excess["matched"]]
        claims.append(
            "- **The matched term makes the policy as uncertain as the reference at the boundary states, and no "
            f"more** (|H_pi - H_ref| at most {MATCHED_TOLERANCE:g} nats per action dimension): "
            f"{'holds' if all(within) else 'does not hold'} ({sum(within)} of {len(within)} runs within; mean "
            f"{np.mean(excess['matched']):+.3f} per dimension)."
        )
    if "sampled" in excess:
        above = [x > MATCHED_TOLERANCE for x in excess["sampled"]]
        claims.append(
            "- **The literal term (`sampled`), maximised without a target, makes the policy less certain than the "
            f"reference at the boundary states** (H_pi - H_ref above {MATCHED_TOLERANCE:g} nats per action "
            f"dimension): {'holds' if all(above) else 'does not hold'} ({sum(above)} of {len(above)} runs; mean "
            f"{np.mean(excess['sampled']):+.3f} per dimension)."
        )
    return [*lines, ""], claims


def _action_dims(env_id: str) -> int:
    """The number of action dimensions of ``env_id``."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return int(np.prod(env.action_space.shape or (1,)))
    finally:
        env.close()


#: the smallest AUROC gain over CQL, on every seed, of the claim that BCQL's entropy flags states off the data
AUROC_GAIN = 0.1


def ood_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """The policy's entropy as a flag of states off the data: AUROC per task, kind of state and model; the claim per
    BCQL: its AUROC above CQL's by :data:`AUROC_GAIN` on every (task, seed) pair and kind."""
    lines = [
        "## Entropy as a flag of states off the data",
        "",
        "The AUROC of each policy's entropy as a score for telling states off the data (the positives, a higher "
        f"entropy expected there) from data states: `{scale.ood_level}`-level states of the env (`other policy`) and "
        f"the data states noised by {scale.ood_noise:g} dataset std (`noised`); 0.5 is chance, 1 a perfect flag, "
        "below 0.5 a policy more certain off the data than on it. The data states are those the "
        "models trained on (there is no held-out part of the data). Mean ± std over seeds.",
        "",
    ]
    models = ["cql", *scale.bcql_variants]
    labels = [_variant_label(m, scale) for m in models]
    kinds = ("other policy", "noised")
    lines += ["| task | states | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(models)]
    for task in scale.task_names:
        mine = [r["models"] for r in records if f"{r['env_id']}-{r['level']}" == task]
        for kind in kinds if mine else ():
            cells = [mean_std([m[model][f"auroc {kind}"] for m in mine if model in m], 3) for model in models]
            lines.append(f"| {task} | {kind} | " + " | ".join(cells) + " |")
    claims = []
    for model in models[1:]:
        label = _variant_label(model, scale)
        gains = [r["models"][model][f"auroc {k}"] - r["models"]["cql"][f"auroc {k}"] for r in records for k in kinds
                 if model in r["models"]]  # fmt: skip
        claim = f"**{label}'s entropy flags states off the data better than CQL's** (AUROC above by {AUROC_GAIN:g})"
        if not gains:
            claims.append(f"- {claim}: not judged (jobs missing).")
            continue
        hits = sum(gain >= AUROC_GAIN for gain in gains)
        mean, low, high = paired_difference_interval(gains)
        claims.append(
            f"- {claim}: {'holds' if hits == len(gains) else 'does not hold'} ({hits} of {len(gains)} (task, seed, "
            f"states) cases; the gain {mean:+.3f} [{low:+.3f}, {high:+.3f}])."
        )
    return [*lines, ""], claims


def coverage_section(scale: Scale, records: list[dict], folder: pathlib.Path, plot: str | None = None) -> Section:
    """A hole in the data: per task, each model's score from the env's own starts and from starts at each depth
    inside the hole; the claim per BCQL: its paired difference from CQL (the mean over the depths) above 0 under the
    shift, and above its difference from the env's own starts (an edge that is there from every start is not the
    hole's)."""
    lines = [
        "## A hole in the data: starts where the data never went",
        "",
        f"Each task's data without the states at one end of one coordinate ({scale.coverage_percentile:g}% kept); "
        f"a CQL and a BCQL per seed ({len(scale.coverage_seeds)} seeds, paired) trained on it, scored from the env's "
        "own starts and from starts with that coordinate at a depth inside the hole (0%: at the cut, 100%: at the "
        "data's extreme on the cut side); the claim reads the mean over the depths. Mean ± std over seeds.",
        "",
    ]
    models = ["cql", *scale.bcql_variants]
    labels = [_variant_label(m, scale) for m in models]
    lines += ["| task | start | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(models)]
    by = {(r["variant"], f"{r['env_id']}-{r['level']}", r["seed"]): r for r in records}
    for task, (dimension, _, side) in scale.coverage_cut.items():
        mine = [r for (_, t, _), r in by.items() if t == task]
        if not mine:
            continue

        rows = {model: [r for (m, t, _), r in by.items() if m == model and t == task] for model in models}
        cells = " | ".join(mean_std([r["nominal"] for r in rows[model]]) for model in models)
        lines.append(f"| {task} | the env's own | {cells} |")
        for depth, start in mine[0]["starts"].items():
            where = f"coordinate {dimension} at {start['value']:.3g} ({depth}% into the hole {side} "
            where += f"{mine[0]['threshold']:.3g})"
            cells = " | ".join(mean_std([r["starts"][depth]["score"] for r in rows[model]]) for model in models)
            lines.append(f"| {task} | {where} | {cells} |")
    claims = []
    for model in models[1:]:
        label = _variant_label(model, scale)
        pairs = [(r, by[("cql", t, s)]) for (m, t, s), r in by.items() if m == model and ("cql", t, s) in by]
        claim = (
            f"**{label} scores above CQL from starts inside the data's hole, and level with it from the env's own** "
            "(the paper's motivation: states outside the data)"
        )
        if not pairs:
            claims.append(f"- {claim}: not judged (jobs missing).")
            continue
        shifted = np.array([b["shifted"] - c["shifted"] for b, c in pairs])
        nominal = np.array([b["nominal"] - c["nominal"] for b, c in pairs])
        # the gain the hole explains: BCQL's edge from the shifted starts beyond its edge from the env's own
        result = (
            "holds" if paired_verdict(shifted) == "holds" and paired_verdict(shifted - nominal) == "holds"
            else "does not hold" if paired_verdict(shifted) == "does not hold"
            else "not resolved at this scale"
        )  # fmt: skip
        claims.append(
            f"- {claim}: {result} ({label} - CQL: shifted {_paired_intervals(shifted)}; nominal "
            f"{_paired_intervals(nominal)}; shifted - nominal {_paired_intervals(shifted - nominal)}: the edge the "
            "hole explains)."
        )
    return [*lines, ""], claims
