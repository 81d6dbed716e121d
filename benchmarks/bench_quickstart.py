"""The main job over seeds: BC's, CQL's and BCQL's normalised scores against the behaviour policy's, and the
job's wall time.

Runs ``python -m sb3_bcql.quickstart --seed N`` as a user would, one process per seed, each on a fresh
``MINARI_DATASETS_PATH`` (``benchmarks/_work/quickstart/seed<N>``, emptied first), so that the wall time
includes building the dataset (the SAC expert, then its noisy episodes). Writes each seed's references, scores,
margins over the behaviour policy and wall time into ``results/quickstart_margins.md``.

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

NAMES = {"behaviour policy (the data)": "behaviour", "BC": "BC", "CQL": "CQL", "BCQL": "BCQL"}
LEARNED = ("BC", "CQL", "BCQL")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()

    runs: list[dict] = []
    for seed in args.seeds:
        root, out = WORK / "quickstart" / f"seed{seed}", WORK / "quickstart" / f"run{seed}"
        shutil.rmtree(root, ignore_errors=True)
        shutil.rmtree(out, ignore_errors=True)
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
    """The results table of the seeds run so far (each seed's dataset has its own random return)."""
    from sb3_bcql.reproduce.sections import mean_std

    scores = {
        short: np.asarray([run["policies"][name]["mean_normalized"] for run in runs]) for name, short in NAMES.items()
    }
    margins = {name: scores[name] - scores["behaviour"] for name in LEARNED}
    seconds = [run["wall_seconds"] for run in runs]
    lines = [
        "`python -m sb3_bcql.quickstart --seed N` at its defaults, one process per seed on a fresh "
        "`MINARI_DATASETS_PATH` (the SAC expert and its noisy-expert data built with that seed; the wall time "
        "includes the build). Normalised scores: the behaviour policy's is the mean over the data's episodes; "
        "BC's, CQL's and BCQL's over 10 evaluation episodes.",
        "",
        "| seed | returns at 0 / 100 | behaviour policy | BC | CQL | BCQL | CQL - behaviour | BCQL - behaviour "
        "| wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, run in enumerate(runs):
        low, high = run["ref_scores"]
        lines.append(
            f"| {run['seed']} | {low:.1f} / {high:.1f} | {scores['behaviour'][i]:.1f} | {scores['BC'][i]:.1f} "
            f"| {scores['CQL'][i]:.1f} | {scores['BCQL'][i]:.1f} | {margins['CQL'][i]:+.1f} "
            f"| {margins['BCQL'][i]:+.1f} | {seconds[i]:.0f} s |"
        )
    lines.append(
        f"| mean ± std | | {mean_std(scores['behaviour'])} | {mean_std(scores['BC'])} | {mean_std(scores['CQL'])} "
        f"| {mean_std(scores['BCQL'])} | {mean_std(margins['CQL'])} | {mean_std(margins['BCQL'])} "
        f"| {np.mean(seconds):.0f} s (max {np.max(seconds):.0f} s) |"
    )
    sources = sorted({run["ref_source"] for run in runs})
    lines += [
        "",
        "The references of each seed's dataset: " + " / ".join(sources) + ".",
        "",
        f"Smallest margin over the behaviour policy: CQL {margins['CQL'].min():+.1f}, BCQL "
        f"{margins['BCQL'].min():+.1f} (of {len(runs)} seeds).",
    ]
    data = {"runs": runs}
    return write_results("quickstart_margins", "\n".join(lines), data)


if __name__ == "__main__":
    main()
