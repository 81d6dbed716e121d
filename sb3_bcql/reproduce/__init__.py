"""One command for the paper's claims: ``python -m sb3_bcql.reproduce --scale tiny|cpu|paper``.

:mod:`sb3_bcql.reproduce.scales` says what each scale runs, :mod:`sb3_bcql.reproduce.experiments` trains and
measures, :mod:`sb3_bcql.reproduce.jobs` cuts that into independent jobs, and :mod:`sb3_bcql.reproduce.report`
turns their results into one markdown report with a verdict per claim.
"""

from sb3_bcql.reproduce.jobs import Job, jobs, prepare, run_job, run_jobs
from sb3_bcql.reproduce.report import write_report
from sb3_bcql.reproduce.scales import EXPERIMENTS, SCALES, Scale

__all__ = ["EXPERIMENTS", "SCALES", "Job", "Scale", "jobs", "prepare", "run_job", "run_jobs", "write_report"]
