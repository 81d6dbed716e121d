"""The boundary term on two backbones: BCQL against CQL and BIQL against IQL, on the same data and seeds.

For each task and seed: a CQL, then a BCQL whose reference is that CQL; an IQL with a state-dependent log std
(BIQL's policy), then a BIQL whose reference is that IQL. Each pair differs by the boundary term only (with
``boundary_weight=0`` the second reproduces the first), so the paired difference over seeds is the term's effect.
Reported per model: the normalised score (``--episodes`` evaluation episodes), the gradient steps/s of
``learn()`` (the generator's fit timed apart), and for the boundary models the diagnostics at their boundary states
(the policy's and the reference's entropy there and at data states, the change of the data states' actions).

Run: ``python benchmarks/bench_boundary_backbones.py [--tasks InvertedPendulum-v5:medium Pendulum-v1:medium]
[--seeds 0 1 2] [--steps 3000] [--estimator sampled]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import SMALL_TASK_MODEL, task_dataset, write_results  # noqa: E402

PAIRS = (("CQL", "BCQL"), ("IQL", "BIQL"))
DIAGNOSTICS = ("policy_entropy_generated", "ref_entropy_generated", "policy_entropy_data", "ref_entropy_data")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["InvertedPendulum-v5:medium", "Pendulum-v1:medium"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps of every model")
    parser.add_argument("--generator-steps", type=int, default=1000)
    parser.add_argument("--estimator", default="sampled", help="boundary_entropy_estimator of BCQL and BIQL")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    import numpy as np
    import torch as th
    from scipy import stats

    from sb3_bcql import BCQL, BIQL, CQL, IQL, evaluate_normalized

    th.set_num_threads(args.threads)
    rows: dict[str, dict[str, list[dict[str, float]]]] = {}
    for task in args.tasks:
        env_id, level = task.split(":")
        dataset = task_dataset(env_id, level)
        rows[task] = {name: [] for pair in PAIRS for name in pair}
        for seed in args.seeds:
            common = dict(dataset=dataset, seed=seed, **SMALL_TASK_MODEL)
            iql_policy = {"policy_kwargs": {**SMALL_TASK_MODEL["policy_kwargs"], "state_dependent_std": True}}
            for backbone, boundary, backbone_settings in ((CQL, BCQL, {}), (IQL, BIQL, iql_policy)):
                start = time.perf_counter()
                base = backbone("MlpPolicy", None, **{**common, **backbone_settings}).learn(args.steps)
                seconds = time.perf_counter() - start
                model = boundary(
                    "MlpPolicy", None, **common, reference_policy=base, generator_steps=args.generator_steps,
                    boundary_entropy_estimator=args.estimator,
                )  # fmt: skip
                start = time.perf_counter()
                model.fit_boundary_generator()
                fit_seconds = time.perf_counter() - start
                start = time.perf_counter()
                model.learn(args.steps)
                boundary_seconds = time.perf_counter() - start
                diagnostics = model.boundary_diagnostics()
                for name, trained, spent in (
                    (backbone.__name__, base, seconds), (boundary.__name__, model, boundary_seconds),
                ):  # fmt: skip
                    result = evaluate_normalized(trained, n_eval_episodes=args.episodes, seed=1000 + seed)
                    score = result.mean_normalized
                    row = {"seed": seed, "score": float(score), "steps_per_s": args.steps / spent}
                    if trained is model:
                        row |= {key: float(diagnostics[key]) for key in DIAGNOSTICS} | {"fit_s": fit_seconds}
                    rows[task][name].append(row)
                    print(task, seed, trained.__class__.__name__, {k: round(v, 3) for k, v in row.items()}, flush=True)

    lines = [
        f"Per task, seeds {args.seeds}: each backbone for {args.steps} gradient steps, then its boundary model with "
        f"that backbone as its reference ({args.generator_steps} generator steps, `boundary_entropy_estimator="
        f'"{args.estimator}"`, lambda 1, beta_G 1), the same steps. Nets 2x64, batch 256, {args.threads} torch '
        f"thread(s); {args.episodes} evaluation episodes. Paired difference over seeds: mean [95% t-interval].",
        "",
        "| task | model | score (mean ± sd) | boundary − backbone | steps/s | step time vs backbone | H_pi − H_ref at "
        "boundary states | H_pi at boundary − at data |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, models in rows.items():
        for backbone, boundary in PAIRS:
            base, ours = models[backbone], models[boundary]
            base_scores = np.array([r["score"] for r in base])
            our_scores = np.array([r["score"] for r in ours])
            diff = our_scores - base_scores
            half = stats.t.ppf(0.975, len(diff) - 1) * diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else 0
            base_rate = float(np.median([r["steps_per_s"] for r in base]))
            our_rate = float(np.median([r["steps_per_s"] for r in ours]))
            excess = np.mean([r["policy_entropy_generated"] - r["ref_entropy_generated"] for r in ours])
            spread = np.mean([r["policy_entropy_generated"] - r["policy_entropy_data"] for r in ours])
            lines.append(
                f"| {task} | {backbone} | {base_scores.mean():.1f} ± {base_scores.std(ddof=1):.1f} | | {base_rate:.0f} "
                "| 1.00x | | |"
            )
            lines.append(
                f"| {task} | {boundary} | {our_scores.mean():.1f} ± {our_scores.std(ddof=1):.1f} | {diff.mean():+.1f} "
                f"[{diff.mean() - half:+.1f}, {diff.mean() + half:+.1f}] | {our_rate:.0f} | "
                f"{base_rate / our_rate:.2f}x | {excess:+.2f} | {spread:+.2f} |"
            )
    fits = [r["fit_s"] for models in rows.values() for name in ("BCQL", "BIQL") for r in models[name]]
    lines += [
        "",
        f"Generator fits ({args.generator_steps} steps): {min(fits):.1f}-{max(fits):.1f} s. Entropies in nats, of the "
        "distributions the actors sample: BCQL's squashed Gaussian (by quadrature), BIQL's Gaussian (closed form).",
    ]
    path = write_results(
        f"boundary_backbones_{args.estimator}", "\n".join(lines), {"rows": rows, "args": vars(args)}
    )  # fmt: skip
    print(path.read_text())


if __name__ == "__main__":
    main()
