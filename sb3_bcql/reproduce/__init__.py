"""One command for the paper's claims: ``python -m sb3_bcql.reproduce --scale tiny|cpu|paper``.

:mod:`sb3_bcql.reproduce.jobs` defines the scales and the independent jobs; :mod:`sb3_bcql.reproduce.report`
turns their results into one markdown report with a verdict per claim.
"""

from sb3_bcql.reproduce.jobs import SCALES, Job, Scale, jobs, prepare, run_job
from sb3_bcql.reproduce.report import write_report

__all__ = ["SCALES", "Job", "Scale", "jobs", "prepare", "run_job", "write_report"]
