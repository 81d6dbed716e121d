"""The paper's claims at a scale, as benchmark results: every job of ``python -m sb3_bcql.reproduce``, its report.

Runs the scale's jobs experiment by experiment in the order main, attacks, robustness, lambda, beta (the attack
sweep, the costliest evaluation, right after the models it needs, so that an interrupted run has it), datasets
and job results under ``benchmarks/_work/``, then writes the report as ``results/reproduce_<scale>.md`` (with the
machine, the command and when the jobs finished), its plots as ``results/reproduce_<scale>_<plot>.png`` and every
job's record in ``results/reproduce_<scale>.json``. A rerun skips the finished jobs.

Run: ``python benchmarks/bench_reproduce.py [--scale cpu]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import shutil
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import RESULTS, WORK, write_results  # noqa: E402

ORDER = ("main", "attacks", "robustness", "lambda", "beta")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="cpu", choices=["tiny", "cpu", "paper"])
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql.reproduce.__main__ import main as reproduce
    from sb3_bcql.reproduce.report import load_results
    from sb3_bcql.reproduce.scales import SCALES

    th.set_num_threads(2)
    out = WORK / f"reproduce-{args.scale}"
    for experiment in ORDER:
        reproduce(["--scale", args.scale, "--out", str(out), "--experiments", experiment])
    report = pathlib.Path(out / "report.md")
    reproduce(["--scale", args.scale, "--out", str(out), "--report"])
    records, _ = load_results(SCALES[args.scale], out)
    finished = [(out / f"{name}.json").stat().st_mtime for name in records]
    when = " to ".join(
        datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        for t in (min(finished), max(finished))
    )
    name = f"reproduce_{args.scale}"
    text = report.read_text()
    for plot in re.findall(r"\]\(([a-z_]+\.png)\)", text):
        shutil.copyfile(out / plot, RESULTS / f"{name}_{plot}")
        text = text.replace(f"]({plot})", f"]({name}_{plot})")
    text = text.replace("# The paper's claims", f"The jobs finished from {when}.\n\n## The paper's claims", 1)
    scale = json.loads((out / "scale.json").read_text())
    path = write_results(name, text, {"scale": scale, "records": records})
    print(path)


if __name__ == "__main__":
    main()
