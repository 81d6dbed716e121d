"""The earlier ``cpu`` run's claims (``results/reproduce_cpu_squashed_jobs/``) judged by the report's current rules.

That run's BCQL used the ``"squashed"`` term (in Eq. 6 and in the generator) at beta_G 1, with ``"sampled"`` beside
it, and its report judged each claim on two independent intervals and robustness on scores under perturbation. This
reads its kept records with the current section functions: paired differences per (task, seed), robustness as each
model's drop from its own unperturbed score. Nothing is trained.

Run: ``python benchmarks/rescore_squashed.py``; writes ``results/reproduce_cpu_squashed_rescored.md``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import tempfile
from collections import defaultdict

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import RESULTS, write_results  # noqa: E402


def main() -> None:
    from sb3_bcql.reproduce import sections
    from sb3_bcql.reproduce.scales import SCALES

    kept = RESULTS / "reproduce_cpu_squashed_jobs"
    scale = dataclasses.replace(
        SCALES["cpu"], estimator="squashed", compared_estimators=("sampled",), beta=1.0,
        experiments=("main", "lambda", "robustness", "attacks"),
    )  # fmt: skip
    records: dict[str, list[dict]] = defaultdict(list)
    for path in sorted(kept.rglob("seed*.json")):
        record = json.loads(path.read_text())
        records[record["experiment"]].append(record)
    functions = {
        "main": sections.main_section,
        "lambda": sections.lambda_section,
        "robustness": sections.robustness_section,
        "attacks": sections.attacks_section,
    }
    claims, tables = [], []
    with tempfile.TemporaryDirectory() as plots:
        for name, section in functions.items():
            lines, verdicts = section(scale, records[name], pathlib.Path(plots))
            claims += verdicts
            if name in ("robustness", "attacks"):  # the drops' table
                start = next(i for i, line in enumerate(lines) if line.startswith("Each model's unperturbed"))
                tables += [f"### {name}", "", *lines[start : start + 3 + len(scale.tasks) + 1], ""]
    text = "\n".join(
        [
            f"The earlier `cpu` run ({sum(map(len, records.values()))} records of `{kept.name}/`) judged by the "
            "report's current rules: paired differences per (task, seed), robustness as each model's drop from its "
            "own unperturbed score.",
            "",
            *claims,
            "",
            *tables,
        ]
    )
    print(write_results("reproduce_cpu_squashed_rescored", text, {"claims": claims}))


if __name__ == "__main__":
    main()
