"""The main job's margins: CQL's and BCQL's normalised scores against the behaviour policy's, over seeds.

Runs ``python -m sb3_bcql.quickstart``'s job (its defaults: ``InvertedPendulum-v5`` medium data from a 10,000-step
SAC behaviour learner, 10,000 steps; CQL and BCQL 3000 gradient steps each) once per seed, each seed with a
dataset of its own (built with that seed under ``benchmarks/_work/quickstart/seed<N>``), and writes each seed's
scores, the margins over the behaviour policy and the wall time of each job.

Run: ``python benchmarks/bench_quickstart.py [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import WORK, write_results  # noqa: E402

NAMES = {"behaviour policy (the data)": "behaviour", "CQL": "CQL", "BCQL": "BCQL"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()

    import torch as th

    from sb3_bcql import quickstart

    th.set_num_threads(2)
    scores: dict[str, list[float]] = {name: [] for name in NAMES.values()}
    seconds: list[float] = []
    references: list[tuple[float, float]] = []
    for seed in args.seeds:
        os.environ["MINARI_DATASETS_PATH"] = str(WORK / "quickstart" / f"seed{seed}")
        start = time.perf_counter()
        results = quickstart.run(quickstart.parse_args(["--seed", str(seed), "--out", str(WORK / f"qs{seed}")]))
        seconds.append(time.perf_counter() - start)
        for name, result in results.items():
            scores[NAMES[name]].append(float(result.mean_normalized))
        references.append(tuple(float(x) for x in results["CQL"].ref_scores))
        source = results["CQL"].ref_source
        # written after every seed, so that an interrupted run keeps the seeds it finished
        path = write_report(args.seeds[: len(seconds)], scores, seconds, references, source)
    print(path.read_text())


def write_report(
    seeds: list[int],
    scores: dict[str, list[float]],
    seconds: list[float],
    references: list[tuple[float, float]],
    source: str,
) -> pathlib.Path:
    """The results table of the seeds run so far (each seed's dataset has reference returns of its own)."""

    def mean_std(values) -> str:  # type: ignore[no-untyped-def]
        return f"{np.mean(values):.1f} ± {np.std(values):.1f}"

    margins = {name: np.asarray(scores[name]) - np.asarray(scores["behaviour"]) for name in ("CQL", "BCQL")}
    lines = [
        "`python -m sb3_bcql.quickstart`'s job at its defaults, one dataset per seed (the SAC behaviour learner and "
        "the data built with that seed). Normalised scores (the behaviour policy's: the mean over the data's "
        f"episodes; CQL's and BCQL's: 10 evaluation episodes); the returns that score 0 and 100 are each seed's "
        f"({source}).",
        "",
        "| seed | returns at 0 / 100 | behaviour policy | CQL | BCQL | CQL - behaviour | BCQL - behaviour "
        "| wall time |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, seed in enumerate(seeds):
        lines.append(
            f"| {seed} | {references[i][0]:.1f} / {references[i][1]:.1f} "
            f"| {scores['behaviour'][i]:.1f} | {scores['CQL'][i]:.1f} | {scores['BCQL'][i]:.1f} | "
            f"{margins['CQL'][i]:+.1f} | {margins['BCQL'][i]:+.1f} | {seconds[i]:.0f} s |"
        )
    lines.append(
        f"| mean ± std | | {mean_std(scores['behaviour'])} | {mean_std(scores['CQL'])} | {mean_std(scores['BCQL'])} | "
        f"{mean_std(margins['CQL'])} | {mean_std(margins['BCQL'])} | {np.mean(seconds):.0f} s |"
    )
    lines += [
        "",
        f"CQL above the behaviour policy in {int((margins['CQL'] > 0).sum())} of {len(seeds)} seeds, "
        f"BCQL in {int((margins['BCQL'] > 0).sum())} of {len(seeds)}.",
    ]
    data = {
        "seeds": seeds,
        "scores": scores,
        "seconds": seconds,
        "ref_scores": [list(pair) for pair in references],
        "ref_source": source,
    }
    return write_results("quickstart_margins", "\n".join(lines), data)


if __name__ == "__main__":
    main()
