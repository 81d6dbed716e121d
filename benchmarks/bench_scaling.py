"""What ``python -m sb3_bcql.reproduce --scale paper`` costs: unit costs measured here, extrapolated to its jobs.

Measured at the paper scale's shapes (its ``net_arch``, ``batch_size``, ``generator_steps``, ``attack_steps``) on
HalfCheetah-v5 data built here (the largest observation and action of the paper's three envs; the random level, as
the cost of a step does not depend on what the data holds), each the median of ``--rounds`` rounds after a warm-up:

- seconds per gradient step of CQL and of BCQL;
- seconds per step of the boundary generator's fit at a given beta_G, and of a whole ``"auto"`` fit (the paper's
  rule: up to one fit per value of its grid), per generator step;
- seconds per env step of an evaluation episode and of an attacked one (the attacker's projected-gradient steps at
  every env step);
- the peak memory of a process holding a dataset of ``n`` transitions, at two ``n``, extrapolated linearly to the
  paper's ``data_steps``.

Then each job kind's work at the paper scale is counted from the scale's settings (gradient steps, fits, episodes
of at most 1000 steps: an upper bound, as episodes that end early cost less) and multiplied by the unit costs:
CPU-hours per kind and in all, and the gradient steps in all (divide by a GPU's steps per second, e.g. from
``benchmarks/gpu_check.sh``, for its GPU-hours). Writes ``results/scaling.md`` and ``results/scaling.json``.

Run: ``python benchmarks/bench_scaling.py [--rounds 3] [--steps 150]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time
from collections import Counter
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import WORK, write_results  # noqa: E402

ENV_ID = "HalfCheetah-v5"
#: the longest episode of the paper's envs (their TimeLimit)
EPISODE_STEPS = 1000

#: a process training a CQL for 20 steps on a dataset: its resident memory then (kB); the peak over its life is
#: no measure of the data, as importing the libraries passes through a transient larger than the data
MEMORY_PROBE = """
import sys
from sb3_bcql import CQL
model = CQL("MlpPolicy", None, dataset=sys.argv[1], batch_size=int(sys.argv[2]),
            policy_kwargs={"net_arch": [int(n) for n in sys.argv[3].split(",")]})
model.learn(20)
print(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmRSS:")))
"""


def dataset_for(n: int) -> str:
    """The id of the HalfCheetah random data of ``n`` transitions."""
    return f"scaling-{n // 1000}k/halfcheetah/random-v0"


def timed(prepare: Any, work: Any, rounds: int) -> float:
    """The median over ``rounds`` of ``work(prepare())``'s wall time (``prepare`` untimed), after one untimed call."""
    work(prepare())
    times = []
    for _ in range(rounds):
        thing = prepare()
        start = time.perf_counter()
        work(thing)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(paper: Any, steps: int, rounds: int) -> dict[str, float]:
    """The unit costs, in seconds (see the module's docstring)."""
    import gymnasium as gym

    from sb3_bcql import BCQL, CQL
    from sb3_bcql.evaluation import dataset_observation_std
    from sb3_bcql.evaluation.attacks import AdversarialObservation

    dataset = dataset_for(20_000)
    settings = {"dataset": dataset, "batch_size": paper.batch_size, "policy_kwargs": {"net_arch": list(paper.net_arch)}}
    cql = CQL("MlpPolicy", None, seed=0, **settings)
    learn = lambda model: model.learn(steps, reset_num_timesteps=False)  # noqa: E731
    units = {"cql_step": timed(lambda: cql, learn, rounds) / steps}

    def bcql(beta: float | str = 1.0, generator_steps: int = 50) -> Any:
        return BCQL("MlpPolicy", None, reference_policy=cql, generator_steps=generator_steps, seed=0,
                    generator_kwargs={"entropy_weight": beta}, **settings)  # fmt: skip

    fit_steps = max(steps, 100)
    fit = lambda model: model.fit_boundary_generator(progress=False)  # noqa: E731
    units["generator_step"] = timed(lambda: bcql(1.0, fit_steps), fit, rounds) / fit_steps
    units["auto_fit_per_generator_step"] = timed(lambda: bcql("auto", fit_steps), fit, 1) / fit_steps
    model = bcql()
    model.fit_boundary_generator(progress=False)
    units["bcql_step"] = timed(lambda: model, learn, rounds) / steps

    def run_episodes(env: gym.Env, n: int) -> None:
        obs, _ = env.reset(seed=0)
        for _ in range(n):
            action, _ = cql.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()

    units["env_step"] = timed(lambda: gym.make(ENV_ID), lambda env: run_episodes(env, 2000), rounds) / 2000
    std = dataset_observation_std(dataset)

    def attacked() -> gym.Env:
        return AdversarialObservation(gym.make(ENV_ID), cql, 0.1, "min_q", std=std, steps=paper.attack_steps, seed=0,
                                      victim=cql)  # fmt: skip

    units["attacked_env_step"] = timed(attacked, lambda env: run_episodes(env, 100), rounds) / 100

    from stable_baselines3 import SAC

    def sac() -> Any:  # the builder's behaviour learner (SB3's defaults), past its random warm-up
        agent = SAC("MlpPolicy", gym.make(ENV_ID), learning_starts=100, seed=0)
        agent.learn(101)
        return agent

    units["sac_step"] = timed(sac, lambda agent: agent.learn(steps, reset_num_timesteps=False), rounds) / steps
    return units


def memory(paper: Any, sizes: tuple[int, int]) -> dict[str, float]:
    """Resident memory (MiB) of a process training a CQL on ``n`` transitions, for each of ``sizes``, and the line
    through them at the paper's ``data_steps``."""
    peaks = {}
    for n in sizes:
        result = subprocess.run(
            [sys.executable, "-c", MEMORY_PROBE, dataset_for(n), str(paper.batch_size),
             ",".join(str(h) for h in paper.net_arch)],
            capture_output=True, text=True, check=True, env={**os.environ, "OMP_NUM_THREADS": "2"},
        )  # fmt: skip
        peaks[n] = int(result.stdout.split()[-1]) / 1024
    (n0, m0), (n1, m1) = sorted(peaks.items())
    per_transition = (m1 - m0) / (n1 - n0)
    return {
        **{f"mib_{n}": m for n, m in peaks.items()},
        "mib_per_million_transitions": per_transition * 1e6,
        "mib_at_data_steps": m0 + per_transition * (paper.data_steps - n0),
    }


def work_per_kind(paper: Any) -> dict[str, dict[str, float]]:
    """What the jobs of each kind do at the paper scale, summed over its jobs: gradient steps of CQL and BCQL,
    generator steps (``"auto"`` fits counted apart, at their measured cost per generator step), env steps of
    evaluation and of attacked evaluation. Models that jobs share are counted once, at the job that trains them
    first in the listed order."""
    from sb3_bcql.reproduce import jobs

    every = jobs(paper)
    pairs = len({(job.env_id, job.level, job.seed) for job in every})
    evals = (paper.steps // paper.eval_every if paper.eval_every else 1) * paper.episodes * EPISODE_STEPS
    k = paper.generator_steps
    auto = paper.beta == "auto"
    kinds: dict[str, dict[str, float]] = {}

    def add(kind: str, **amounts: float) -> None:
        totals = kinds.setdefault(kind, Counter())
        for key, value in amounts.items():
            totals[key] += value * pairs

    counts = Counter(job.experiment for job in every)
    per_pair = {kind: n / pairs for kind, n in counts.items()}
    bcqls = per_pair["main"] - 1  # the main BCQLs of a task and seed (one per estimator)
    # main: a CQL, a reference CQL (reference_steps, shared by every BCQL of the seed), the BCQLs, each evaluated
    add("main", cql_steps=paper.steps + paper.reference_steps, bcql_steps=bcqls * paper.steps,
        auto_fit_steps=bcqls * k if auto else 0, generator_steps=0 if auto else bcqls * k,
        env_steps=per_pair["main"] * evals)  # fmt: skip
    # lambda: 0 is the main CQL and 1 the main BCQL (saved); every other value a BCQL of its own
    new = sum(1 for lam in paper.lambdas if lam not in (0.0, 1.0))
    add("lambda", bcql_steps=new * paper.steps, auto_fit_steps=new * k if auto else 0,
        generator_steps=0 if auto else new * k, env_steps=new * evals)  # fmt: skip
    # beta: one generator fit at each value (no RL step)
    add("beta", generator_steps=len(paper.betas) * k)
    # robustness: the unperturbed env once, then each scale of each perturbation, per main model
    conditions = 1 + sum(
        len([x for x in sweep if x > 0]) for sweep in (paper.obs_noise, paper.init_noise, paper.pushes)
    )
    add("robustness", env_steps=per_pair["main"] * conditions * paper.episodes * EPISODE_STEPS)
    # attacks: an attacker CQL of its own seed, then 3 attacks at each epsilon > 0, per main model
    attacked = len([e for e in paper.epsilons if e > 0]) * 3
    add("attacks", cql_steps=paper.steps, env_steps=per_pair["main"] * paper.episodes * EPISODE_STEPS,
        attacked_env_steps=per_pair["main"] * attacked * paper.episodes * EPISODE_STEPS)  # fmt: skip
    # estimators: per checked form, a BCQL started from the saved CQL, its own fit, check_steps steps
    forms = len(paper.checked_estimators)
    add("estimators", bcql_steps=forms * paper.check_steps, auto_fit_steps=forms * k if auto else 0,
        generator_steps=0 if auto else forms * k, env_steps=forms * paper.episodes * EPISODE_STEPS)  # fmt: skip
    add("ood", env_steps=0)  # diagnostics of saved models at data states: no training, no episodes
    # the data: one SAC behaviour learner per env (its checkpoints give every level), each level's rollouts
    envs = len({env_id for env_id, _ in paper.tasks})
    kinds["build"] = {"jobs": len(paper.tasks), "sac_steps": envs * (paper.sac_steps or 0),
                      "env_steps": len(paper.tasks) * paper.data_steps}  # fmt: skip
    for kind, totals in kinds.items():
        totals["jobs"] = counts[kind] if kind in counts else totals["jobs"]
    return {kind: dict(totals) for kind, totals in kinds.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=150, help="gradient steps a timed round")
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql.datasets import build_datasets
    from sb3_bcql.reproduce import SCALES

    th.set_num_threads(2)
    import minari

    paper = SCALES["paper"]
    sizes = (20_000, 200_000)
    for n in sizes:
        if dataset_for(n) not in minari.list_local_datasets():
            build_datasets(ENV_ID, ["random"], n_steps=n, namespace=dataset_for(n).split("/")[0], progress=False)
    units = measure(paper, args.steps, args.rounds)
    mem = memory(paper, sizes)
    kinds = work_per_kind(paper)
    cost = {"cql_steps": "cql_step", "bcql_steps": "bcql_step", "generator_steps": "generator_step",
            "auto_fit_steps": "auto_fit_per_generator_step", "env_steps": "env_step",
            "attacked_env_steps": "attacked_env_step", "sac_steps": "sac_step"}  # fmt: skip
    rows, total_hours = [], 0.0
    for kind, work in kinds.items():
        hours = sum(work.get(key, 0.0) * units[unit] for key, unit in cost.items()) / 3600
        total_hours += hours
        steps = work.get("cql_steps", 0) + work.get("bcql_steps", 0)
        sac = f" + {work['sac_steps'] / 1e6:.0f} M of SAC" if work.get("sac_steps") else ""
        rows.append(
            f"| {kind} | {work['jobs']:.0f} | {steps / 1e6:.1f} M{sac} | {hours:,.1f} | {hours / work['jobs']:.2f} |"
        )
    gradient_steps = sum(w.get("cql_steps", 0) + w.get("bcql_steps", 0) for w in kinds.values())
    lines = [
        "Unit costs at the paper scale's shapes (nets "
        f"{'x'.join(str(h) for h in paper.net_arch)}, batch {paper.batch_size}), on {ENV_ID} data, median of "
        f"{args.rounds} rounds of {args.steps} steps:",
        "",
        "| unit | seconds |",
        "|---|---|",
        *[f"| {name.replace('_', ' ')} | {value:.4g} |" for name, value in units.items()],
        "",
        f"Resident memory of one job's process: {mem['mib_20000']:.0f} MiB with 20k transitions, "
        f"{mem['mib_200000']:.0f} MiB with 200k; {mem['mib_per_million_transitions']:.0f} MiB more per million "
        f"transitions, so about {mem['mib_at_data_steps']:.0f} MiB at the paper's {paper.data_steps:,} "
        "(observations of 17 and actions of 6 numbers; an env of larger observations holds proportionally more).",
        "",
        f"The paper scale's {sum(w['jobs'] for k, w in kinds.items() if k != 'build'):.0f} jobs and its "
        f"{len(paper.tasks)} data builds, their work counted from its settings and costed at these units (episodes "
        "at 1000 steps, an upper bound), in hours of this machine (its 2 cores):",
        "",
        "| kind | jobs | gradient steps | hours | hours a job |",
        "|---|---|---|---|---|",
        *rows,
        f"| all | {sum(w['jobs'] for w in kinds.values()):.0f} | {gradient_steps / 1e6:.0f} M | {total_hours:,.0f} | |",
        "",
        f"The {gradient_steps / 1e6:.0f} M CQL and BCQL gradient steps take {gradient_steps / 3600:,.0f} / s GPU-hours "
        f"at s steps per second (e.g. {gradient_steps / 3600 / 500:,.0f} at 500, {gradient_steps / 3600 / 1000:,.0f} "
        "at 1000): `benchmarks/gpu_check.sh` measures s on a GPU.",
    ]
    path = write_results(
        "scaling", "\n".join(lines),
        {"units_s": units, "memory_mib": mem, "work_per_kind": kinds, "cpu_hours": total_hours,
         "gradient_steps": gradient_steps, "scale": json.loads(json.dumps(dataclasses.asdict(paper)))},
    )  # fmt: skip
    print(path.read_text())


if __name__ == "__main__":
    main()
