"""The rl-zoo path end to end: ``python -m sb3_bcql.train`` for CQL and BCQL, several seeds, then the plot.

Builds the small entry's dataset (once, under ``benchmarks/_work/minari``), runs the real CLI for each
algorithm and seed with periodic evaluations, then ``python -m sb3_bcql.plot`` for the learning curves
(normalised score vs gradient steps). Writes the final scores, the wall time of each run, and the plot.

Run: ``python benchmarks/bench_zoo.py [--env InvertedPendulum-v5] [--seeds 0 1 2] [-n 3000]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import RESULTS, WORK, write_results  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--level", default="random", help="dataset level of the env's default entry")
    parser.add_argument("--data-steps", type=int, default=5000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("-n", "--n-timesteps", type=int, default=3000)
    parser.add_argument("--eval-freq", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=10)
    args = parser.parse_args()

    env = {**os.environ, "MINARI_DATASETS_PATH": str(WORK / "minari")}
    from sb3_bcql.datasets.builder import default_dataset_id, env_short_name

    dataset = default_dataset_id(args.env, args.level)
    if not (WORK / "minari" / dataset).is_dir():
        subprocess.run(
            [sys.executable, "-m", "sb3_bcql.datasets", "build", "--env", args.env, "--levels", args.level]
            + ["--steps", str(args.data_steps), "--sac-steps", str(args.data_steps), "--quiet"],
            env=env,
            check=True,
        )
    logs = WORK / f"zoo_logs_{env_short_name(args.env)}"
    shutil.rmtree(logs, ignore_errors=True)
    timings = {}
    for algo in ("cql", "bcql"):
        for seed in args.seeds:
            command = [sys.executable, "-m", "sb3_bcql.train", "--algo", algo, "--env", args.env]
            command += ["--dataset", dataset, "-n", str(args.n_timesteps), "--eval-freq", str(args.eval_freq)]
            command += ["--eval-episodes", str(args.eval_episodes), "--seed", str(seed), "-f", str(logs)]
            command += ["--verbose", "0"]
            start = time.perf_counter()
            subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL)
            timings[f"{algo}-{seed}"] = time.perf_counter() - start
            print(f"{algo} seed {seed}: {timings[f'{algo}-{seed}']:.0f} s", flush=True)

    from sb3_bcql.zoo.plots import collect_curves, plot_curves

    curves = collect_curves(str(logs), ["cql", "bcql"], args.env)
    name = f"zoo_{env_short_name(args.env)}_{args.level}"
    plot_curves(curves, RESULTS / f"{name}.png", title=f"{args.env}, {dataset}")
    rows = [
        "| algo | dataset | seeds | final normalised score (mean ± std over seeds) | per-eval means |",
        "|---|---|---|---|---|",
    ]
    for curve in curves:
        mean, std = curve.final
        per_eval = ", ".join(f"{v:.1f}" for v in curve.scores.mean(axis=0))
        rows.append(f"| {curve.algo} | {curve.dataset} | {len(curve.runs)} | {mean:.1f} ± {std:.1f} | {per_eval} |")
    timing = ", ".join(f"{key} {value:.0f} s" for key, value in timings.items())
    markdown = "\n".join(
        [
            f"`python -m sb3_bcql.train` with the `{args.env}` entries of `zoo_hyperparams/` (`-n {args.n_timesteps}`,"
            f" evaluations every {args.eval_freq} steps, {args.eval_episodes} episodes), then `sb3_bcql.plot`.",
            "",
            *rows,
            "",
            f"Wall time of each CLI run (process start to model saved, evaluations included): {timing}.",
            "",
            f"![curves]({name}.png)",
        ]
    )
    data = {
        "curves": [
            {"algo": c.algo, "dataset": c.dataset, "timesteps": c.timesteps.tolist(), "scores": c.scores.tolist()}
            for c in curves
        ],
        "seconds": timings,
    }
    print(write_results(name, markdown, data).read_text())


if __name__ == "__main__":
    main()
