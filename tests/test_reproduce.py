"""``python -m sb3_bcql.reproduce`` at the tiny scale: every job, the report and its sections, --list/--job/--report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_bcql.reproduce import SCALES, jobs
from sb3_bcql.reproduce.__main__ import main
from sb3_bcql.reproduce.report import interval_estimates, iqm, verdict

TINY = SCALES["tiny"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    main(["--scale", "tiny", "--out", str(out)])
    return out


def test_the_tiny_report_runs_end_to_end_and_holds_every_section(finished):
    report = (finished / "report.md").read_text()
    for section in (
        "## The claims",
        "## Table 1",
        "## Table 2",
        "## Table 3",
        "## Robustness under observation attacks",
    ):
        assert section in report
    assert f"{len(jobs(TINY))} of {len(jobs(TINY))} jobs finished" in report
    assert report.count("- **") == 5  # a verdict per claim
    assert "not judged" not in report and (finished / "attacks.png").stat().st_size > 0
    record = json.loads(jobs(TINY)[1].path(finished).read_text())  # main, BCQL
    assert record["variant"] == "bcql" and np.isfinite(record["score"]) and record["diagnostics"]["kl"] >= 0


def test_list_job_and_report(finished, capsys):
    main(["--scale", "tiny", "--out", str(finished), "--list"])
    listed = capsys.readouterr().out.strip().splitlines()
    assert len(listed) == len(jobs(TINY)) and all(line.endswith("\tdone") for line in listed)
    target = jobs(TINY)[3]
    before = target.path(finished).read_text()
    target.path(finished).unlink()
    main(["--scale", "tiny", "--out", str(finished), "--report"])
    assert f"missing: {target.name}" in (finished / "report.md").read_text()
    main(["--scale", "tiny", "--out", str(finished), "--job", "3"])
    after = json.loads(target.path(finished).read_text())
    assert {k: v for k, v in after.items() if k != "seconds"} == {
        k: v for k, v in json.loads(before).items() if k != "seconds"
    }  # the job reruns alone and gives the same result
    main(["--scale", "tiny", "--out", str(finished)])  # a rerun skips every finished job
    assert capsys.readouterr().out.count("skip ") == len(jobs(TINY))
    with pytest.raises(SystemExit, match="--job must be in"):
        main(["--scale", "tiny", "--out", str(finished), "--job", "999"])


def test_the_jobs_of_the_paper_scale():
    paper = jobs(SCALES["paper"])
    assert len({job.env_id + job.level for job in paper}) == 12 and {job.seed for job in paper} == {0, 1, 2, 3}
    assert len(paper) == len({job.name for job in paper})  # one result file per job


def test_intervals_and_verdicts():
    scores = np.arange(40, dtype=float).reshape(10, 4)
    assert iqm(scores) == pytest.approx(np.mean(np.sort(scores.ravel())[10:30]))
    estimates = interval_estimates({"a": scores, "b": scores + 100.0})
    point, low, high = estimates["a"]["IQM"]
    assert low <= point <= high and estimates["b"]["mean"][0] == pytest.approx(scores.mean() + 100)
    assert verdict(estimates["b"]["IQM"], estimates["a"]["IQM"]) == "holds"
    assert verdict(estimates["a"]["IQM"], estimates["b"]["IQM"]) == "does not hold"
    assert verdict(estimates["a"]["IQM"], estimates["a"]["IQM"]).startswith("not resolved")
