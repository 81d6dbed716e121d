"""The reproduction and the zoo's search on a real local Ray cluster (a head started with ``ray start``, 2 CPUs,
bound to the loopback address): the tiny scale to its report, a worker killed mid-job, a 2-trial offline search."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import pytest

ray = pytest.importorskip("ray", reason="the Ray executor's tests need Ray: pip install 'sb3_bcql[ray]'")

import optuna  # noqa: E402

from sb3_bcql.reproduce import SCALES, jobs  # noqa: E402
from sb3_bcql.reproduce.jobs import Job, read_record, run_job  # noqa: E402
from sb3_bcql.reproduce.ray_executor import STARTS, accept_record  # noqa: E402

pytestmark = pytest.mark.ray
REPO = pathlib.Path(__file__).resolve().parents[1]
#: a local cluster's environment: Ray's switch to a node address on the loopback interface, one thread a job
LOOPBACK = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "OMP_NUM_THREADS": "1"}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def run(module: str, *args: str, cwd: pathlib.Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env={**os.environ, **LOOPBACK},
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """``ray start --head`` with 2 CPUs on the loopback address, stopped (its whole process group) at the end."""
    port = free_port()
    log = tmp_path_factory.mktemp("ray_head") / "head.log"
    command = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", "--node-ip-address",
               "127.0.0.1", "--port", str(port), "--num-cpus", "2", "--num-gpus", "0", "--include-dashboard",
               "false", "--disable-usage-stats"]  # fmt: skip
    with open(log, "w") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                   env={**os.environ, **LOOPBACK})  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in log.read_text():
            assert process.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)  # waiting for the head to come up, not timing anything
        yield f"127.0.0.1:{port}"
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):  # SIGKILL: what SIGTERM left of the head's processes
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:  # the whole group has exited
                break
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
        process.wait()


def test_the_tiny_scale_runs_on_the_cluster_to_its_report(head, tmp_path):
    result = run("sb3_bcql.reproduce", "--scale", "tiny", "--out", "out", "--executor", "ray", "--address", head,
                 cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    out = tmp_path / "out"
    assert (out / "report.md").is_file() and "## Table 1" in (out / "report.md").read_text()
    every = jobs(SCALES["tiny"])
    records = {job: read_record(job, out) for job in every}
    assert all(record is not None for record in records.values())
    assert {record["executor"]["name"] for record in records.values()} == {"ray"}
    assert not list((out / STARTS).iterdir())  # every start note removed with its record written
    # a record made on the cluster is the record this process makes of the same job
    job = every[0]
    here = run_job(SCALES["tiny"], job, tmp_path / "here", write=False)
    skip = {"seconds", "finished", "torch_threads", "executor"}
    assert {k: v for k, v in json.loads(json.dumps(here)).items() if k not in skip} == {
        k: v for k, v in records[job].items() if k not in skip
    }
    # a rerun finds every record and runs nothing
    again = run("sb3_bcql.reproduce", "--scale", "tiny", "--out", "out", "--executor", "ray", "--address", head,
                cwd=tmp_path)  # fmt: skip
    assert again.returncode == 0 and "done " not in again.stdout, again.stdout[-2000:]


DRIVER = """
import dataclasses, pathlib, sys
from sb3_bcql.reproduce.ray_executor import run_jobs_on_ray
from sb3_bcql.reproduce.scales import SCALES
scale = dataclasses.replace(SCALES["tiny"], experiments=("main",), seeds=(0,), steps=2000, eval_every=None)
failed = run_jobs_on_ray(scale, pathlib.Path(sys.argv[1]), address=sys.argv[2], progress=False)
sys.exit(1 if failed else 0)
"""


def test_a_job_whose_worker_is_killed_runs_again_and_no_record_is_lost(head, tmp_path):
    scale = dataclasses.replace(SCALES["tiny"], experiments=("main",), seeds=(0,), steps=2000, eval_every=None)
    out = tmp_path / "out"
    victim = Job("main", "InvertedPendulum-v5", "random", "cql", 0)
    note = out / STARTS / f"{victim.name.replace('/', '__')}.log"
    driver = subprocess.Popen([sys.executable, "-c", DRIVER, str(out), head], cwd=tmp_path, env={**os.environ,
                              **LOOPBACK}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (note.is_file() and note.read_text().endswith("\n")):  # the job has started on a worker
        assert driver.poll() is None and time.monotonic() < deadline, driver.stdout.read() if driver.stdout else ""
        time.sleep(0.05)
    killed = int(note.read_text().split()[1])
    assert read_record(victim, out) is None  # mid-job: 2000 steps take seconds
    os.kill(killed, signal.SIGKILL)
    output, _ = driver.communicate(timeout=300)
    assert driver.returncode == 0, output[-3000:]
    records = [read_record(job, out) for job in jobs(scale)]
    assert len(records) == 3 and all(record is not None for record in records)
    record = read_record(victim, out)
    assert record["executor"]["attempt"] == 2 and record["executor"]["pid"] != killed
    assert not list((out / STARTS).iterdir())
    assert not [path for path in out.rglob("*") if path.name.endswith(".tmp") or ".tmp" in path.name]


def test_a_record_sent_back_is_checked_as_one_read_from_disk(tmp_path):
    job = Job("main", "Pendulum-v1", "random", "cql", 0)
    good = {"job": job.name, **dataclasses.asdict(job), "score": 50.0}
    assert "holds nan at score" in accept_record(job, {**good, "score": float("nan")}, tmp_path)
    assert "is not job" in accept_record(job, {**good, "job": "main/x/cql/seed0"}, tmp_path)
    assert not job.path(tmp_path).exists()  # nothing written for a bad record
    assert accept_record(job, good, tmp_path) is None and read_record(job, tmp_path) == good


def test_bad_ray_settings_are_refused_before_any_job(tmp_path):
    port = free_port()  # nothing listens there
    cases = [
        (("--executor", "ray", "--address", f"127.0.0.1:{port}"), f"No Ray cluster answers at 127.0.0.1:{port}"),
        (("--executor", "ray", "--address", "nohost"), "is not HOST:PORT"),
        (("--executor", "ray", "--resources", "mian=1"), "mian, which is no job kind"),
        (("--executor", "ray", "--resources", "main=0"), "is not KIND=CPUS[,GPUS]"),
        (("--address", f"127.0.0.1:{port}"), "options of --executor ray"),
    ]
    for args, message in cases:
        result = run("sb3_bcql.reproduce", "--scale", "tiny", "--out", "out", *args, cwd=tmp_path)
        assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr, args
        assert not (tmp_path / "out").exists()  # refused before any folder was made
    result = run("sb3_bcql.train", "--algo", "cql", "--env", "Pendulum-v1", "--ray-workers", "2", cwd=tmp_path)
    assert result.returncode == 2 and "add -optimize" in result.stderr, result.stderr[-2000:]


def test_a_two_trial_offline_search_runs_on_the_cluster(head, pendulum_random, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    result = run(
        "sb3_bcql.train",
        *("--algo", "cql", "--env", "Pendulum-v1", "--dataset", "random", "-conf", str(REPO / "zoo_hyperparams" /
          "cql.yml"), "-n", "40", "-optimize", "--n-trials", "2", "--n-evaluations", "2", "--storage", storage),
        *("--study-name", "ray", "--sampler", "random", "--pruner", "median", "--seed", "0", "--objective", "ope"),
        *("--ope-steps", "30", "-params", "batch_size:64", "policy_kwargs:dict(net_arch=[32])", "--num-threads", "1"),
        *("--verbose", "0", "--ray-workers", "2", "--ray-address", head),
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    trials = optuna.load_study(study_name="ray", storage=storage).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    assert all(t.user_attrs["worker"] and t.value < 0 for t in trials)  # run by search workers, FQE's values
    assert trials[0].params != trials[1].params  # the workers' samplers drew different trials (seeds 0 and 1)
    assert "2 trials (2 complete)" in result.stdout and "best trial" in result.stdout
