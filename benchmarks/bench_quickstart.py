"""The main job over seeds: BC's, CQL's, IQL's, TD3+BC's and BCQL's normalised scores against the behaviour policy's
and BC's, each learner's training time, and the job's wall time.

Runs ``python -m sb3_bcql.quickstart --seed N`` as a user would, one process per seed, each on a fresh
``MINARI_DATASETS_PATH`` (``benchmarks/_work/quickstart/seed<N>``, emptied first), so that the wall time
includes building the dataset (the SAC behaviour learner and its replay). Writes each seed's references, scores,
CQL's margins over the behaviour policy and over BC, the training times and the wall time into
``results/quickstart_margins.md``.

Run: ``python benchmarks/bench_quickstart.py [--seeds 0 1 2 3 4]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import WORK, write_results  # noqa: E402

NAMES = {
    "behaviour policy (the data)": "behaviour", "BC": "BC", "CQL": "CQL", "IQL": "IQL", "TD3+BC": "TD3+BC",
    "BCQL": "BCQL",
}  # fmt: skip
LEARNED = ("BC", "CQL", "IQL", "TD3+BC", "BCQL")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()

    runs: list[dict] = []
    for seed in args.seeds:
        root, out = WORK / "quickstart" / f"seed{seed}", WORK / "quickstart" / f"run{seed}"
        shutil.rmtree(root, ignore_errors=True)
        shutil.rmtree(out, ignore_errors=True)
        root.parent.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "MINARI_DATASETS_PATH": str(root), "PYTHONWARNINGS": "ignore"}
        command = [sys.executable, "-m", "sb3_bcql.quickstart", "--seed", str(seed), "--out", str(out)]
        start = time.perf_counter()
        with open(WORK / "quickstart" / f"seed{seed}.log", "w") as log:
            subprocess.run(command, env=env, stdout=log, stderr=subprocess.STDOUT, check=True)
        summary = json.loads((out / "results.json").read_text())
        summary["wall_seconds"] = time.perf_counter() - start
        summary["seed"] = seed
        runs.append(summary)
        # written after every seed, so that an interrupted run keeps the seeds it finished
        path = write_report(runs)
    print(path.read_text())


def write_report(runs: list[dict]) -> pathlib.Path:
    """The results table of the seeds run so far (each seed's dataset has its own references)."""
    from sb3_bcql.reproduce.sections import mean_std

    scores = {
        short: np.asarray([run["policies"][name]["mean_normalized"] for run in runs]) for name, short in NAMES.items()
    }
    times = {
        short: np.asarray([run["policies"][name]["train_seconds"] for run in runs], dtype=float)
        for name, short in NAMES.items()
        if short in LEARNED
    }
    over_data = scores["CQL"] - scores["behaviour"]
    over_bc = scores["CQL"] - scores["BC"]
    seconds = [run["wall_seconds"] for run in runs]
    header = " | ".join(NAMES.values())
    lines = [
        "`python -m sb3_bcql.quickstart --seed N` at its defaults, one process per seed on a fresh "
        "`MINARI_DATASETS_PATH` (the SAC behaviour learner and its replay data built with that seed; the wall time "
        "includes the build). Normalised scores: the behaviour policy's is the mean over the data's episodes; "
        "the learners' over 10 evaluation episodes.",
        "",
        f"| seed | returns at 0 / 100 | {header} | CQL - behaviour | CQL - BC | wall time |",
        "|---" * (len(NAMES) + 5) + "|",
    ]
    for i, run in enumerate(runs):
        low, high = run["ref_scores"]
        cells = " | ".join(f"{scores[short][i]:.1f}" for short in NAMES.values())
        lines.append(
            f"| {run['seed']} | {low:.1f} / {high:.1f} | {cells} | {over_data[i]:+.1f} | {over_bc[i]:+.1f} "
            f"| {seconds[i]:.0f} s |"
        )
    means = " | ".join(mean_std(scores[short]) for short in NAMES.values())
    lines.append(
        f"| mean ± std | | {means} | {mean_std(over_data)} | {mean_std(over_bc)} "
        f"| {np.mean(seconds):.0f} s (max {np.max(seconds):.0f} s) |"
    )
    lines += [
        "",
        "Training time of each learner (seconds, mean over the seeds; BCQL's includes fitting its boundary "
        "generator): " + ", ".join(f"{name} {np.mean(times[name]):.0f}" for name in LEARNED) + ".",
        "",
        "The references of each seed's dataset: " + " / ".join(sorted({run["ref_source"] for run in runs})) + ".",
        "",
        f"Smallest margins of CQL (of {len(runs)} seeds): {over_data.min():+.1f} over the behaviour policy, "
        f"{over_bc.min():+.1f} over BC; means {over_data.mean():+.1f} and {over_bc.mean():+.1f}.",
    ]
    data = {"runs": runs}
    return write_results("quickstart_margins", "\n".join(lines), data)


if __name__ == "__main__":
    main()
