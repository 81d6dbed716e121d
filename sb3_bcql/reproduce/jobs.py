"""The runs behind the paper's claims, as independent jobs: what each scale runs, and running one job.

A job is one (experiment, task, variant, seed). It writes one JSON file into the results folder and nothing
else there, needs no other job's output, and is skipped when its file exists; so any scheduler (a SLURM job
array, a Ray cluster, a shell loop) can run them in any order, on any number of machines sharing the folder.

Experiments (the paper's, Shen, Jiang, Tan 2023):

- ``main`` (Table 1): CQL and BCQL (the paper's settings: lambda 1, beta_G 1, a CQL reference trained first),
  the normalised score; BCQL's boundary diagnostics;
- ``beta`` (Table 2): the generator alone, fitted with a CQL reference for each beta_G: the KL divergence of the
  boundary states from the data, and the reference policy's entropy on them and on data states;
- ``lambda`` (Table 3): BCQL's normalised score for each lambda (0 is CQL);
- ``attacks``: CQL and BCQL under RORL's attacks (random, action-diff, min-Q) across epsilon, with one shared
  attacker (a CQL of its own seed) judging both.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from typing import Any

#: the paper's 12 D4RL MuJoCo tasks
PAPER_TASKS = tuple(
    (env_id, level)
    for env_id in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
    for level in ("medium", "medium-replay", "medium-expert", "expert")
)


@dataclasses.dataclass(frozen=True)
class Scale:
    """What a scale runs.

    :param tasks: ``(env id, level)`` pairs; each dataset is ``<namespace>/<env>/<level>-v0``, built by the
        package's builder with ``data_steps`` steps and a ``sac_steps`` SAC behaviour learner where missing
    :param steps: gradient steps of every CQL and BCQL
    :param reference_steps: gradient steps of BCQL's CQL reference
    """

    name: str
    tasks: tuple[tuple[str, str], ...]
    seeds: tuple[int, ...]
    steps: int
    reference_steps: int
    generator_steps: int
    episodes: int
    lambdas: tuple[float, ...]
    betas: tuple[float, ...]
    epsilons: tuple[float, ...]
    attack_steps: int
    data_steps: int
    sac_steps: int | None
    net_arch: tuple[int, ...]
    batch_size: int
    namespace: str


SCALES = {
    # the tests' scale: seconds (random data needs no SAC: InvertedPendulum's references are known)
    "tiny": Scale(
        "tiny", (("InvertedPendulum-v5", "random"),), (0, 1), steps=30, reference_steps=30, generator_steps=10,
        episodes=1, lambdas=(0.0, 1.0), betas=(0.5, 2.0), epsilons=(0.0, 0.3), attack_steps=2, data_steps=1000,
        sac_steps=None, net_arch=(16, 16), batch_size=64, namespace="reproduce-tiny",
    ),
    # two small tasks of different kinds on 2 CPU cores
    "cpu": Scale(
        "cpu", (("InvertedPendulum-v5", "medium"), ("Hopper-v5", "medium")), (0, 1, 2), steps=2000,
        reference_steps=2000, generator_steps=1000, episodes=5, lambdas=(0.0, 0.5, 1.0, 1.5),
        betas=(0.2, 0.5, 1.0, 2.0), epsilons=(0.0, 0.1, 0.2, 0.3), attack_steps=5, data_steps=20_000,
        sac_steps=20_000, net_arch=(64, 64), batch_size=256, namespace="reproduce-cpu",
    ),
    # the paper's protocol: 12 D4RL-style tasks, 1M steps, 4 seeds (GPU-sized: 48+ GPU-hours)
    "paper": Scale(
        "paper", PAPER_TASKS, (0, 1, 2, 3), steps=1_000_000, reference_steps=100_000, generator_steps=5000,
        episodes=10, lambdas=(0.0, 0.5, 1.0, 1.5), betas=(0.2, 0.5, 1.0, 2.0),
        epsilons=(0.0, 0.05, 0.1, 0.15, 0.2, 0.3), attack_steps=10, data_steps=1_000_000, sac_steps=1_000_000,
        net_arch=(256, 256, 256), batch_size=256, namespace="local",
    ),
}  # fmt: skip
#: the seed of the shared attacker is the job's seed plus this
ATTACKER_SEED_OFFSET = 1000


@dataclasses.dataclass(frozen=True)
class Job:
    """One run: its result file is ``<results>/<name>.json``."""

    experiment: str
    env_id: str
    level: str
    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.env_id}-{self.level}/{self.variant}/seed{self.seed}"

    def path(self, results: pathlib.Path) -> pathlib.Path:
        return results / f"{self.name}.json"


def jobs(scale: Scale) -> list[Job]:
    """Every job of ``scale``, in a fixed order (``--job K`` is the K-th)."""
    found = []
    for env_id, level in scale.tasks:
        for seed in scale.seeds:
            found += [Job("main", env_id, level, algo, seed) for algo in ("cql", "bcql")]
            found += [Job("beta", env_id, level, f"beta{beta:g}", seed) for beta in scale.betas]
            found += [Job("lambda", env_id, level, f"lambda{lam:g}", seed) for lam in scale.lambdas]
            found.append(Job("attacks", env_id, level, "cql-bcql", seed))
    return found


def dataset_id(scale: Scale, env_id: str, level: str) -> str:
    from sb3_bcql.datasets.builder import default_dataset_id

    return default_dataset_id(env_id, level, namespace=scale.namespace)


def prepare(scale: Scale) -> list[str]:
    """Build the datasets of ``scale`` that are missing (run once before spreading jobs over machines)."""
    import minari

    from sb3_bcql.datasets import build_datasets

    built = []
    for env_id, level in scale.tasks:
        dataset = dataset_id(scale, env_id, level)
        if dataset not in minari.list_local_datasets():
            build_datasets(
                env_id,
                [level],
                n_steps=scale.data_steps,
                sac_timesteps=scale.sac_steps,
                namespace=scale.namespace,
                progress=False,
            )
            built.append(dataset)
    return built


def _models(scale: Scale, job: Job) -> dict[str, Any]:
    """The keyword arguments every model of the job takes."""
    return {
        "dataset": dataset_id(scale, job.env_id, job.level),
        "seed": job.seed,
        "batch_size": scale.batch_size,
        "policy_kwargs": {"net_arch": list(scale.net_arch)},
    }


def _bcql(scale: Scale, job: Job, **kwargs: Any) -> Any:
    from sb3_bcql import BCQL

    return BCQL(
        "MlpPolicy",
        None,
        reference_policy=kwargs.pop("reference_policy", "cql"),
        reference_steps=scale.reference_steps,
        generator_steps=scale.generator_steps,
        **_models(scale, job),
        **kwargs,
    )


def _score(model: Any, scale: Scale, seed: int) -> float:
    from sb3_bcql import evaluate_normalized

    return float(evaluate_normalized(model, n_eval_episodes=scale.episodes, seed=seed).mean_normalized)


def run_job(scale: Scale, job: Job, results: pathlib.Path) -> dict[str, Any]:
    """Run ``job`` and write its result file (written whole, under a temporary name first)."""
    import torch as th

    from sb3_bcql import CQL

    prepare(scale)
    start = time.perf_counter()
    record: dict[str, Any] = {"job": job.name, **dataclasses.asdict(job), "scale": scale.name}
    if job.experiment == "main":
        if job.variant == "cql":
            model = CQL("MlpPolicy", None, **_models(scale, job)).learn(scale.steps)
        else:
            model = _bcql(scale, job).learn(scale.steps)
            record["diagnostics"] = model.boundary_diagnostics(n_states=512)
        record["score"] = _score(model, scale, job.seed)
    elif job.experiment == "beta":
        beta = float(job.variant.removeprefix("beta"))
        model = _bcql(scale, job, generator_kwargs={"entropy_weight": beta})
        model.fit_boundary_generator()
        record["beta"], record["diagnostics"] = beta, model.boundary_diagnostics(n_states=512)
    elif job.experiment == "lambda":
        lam = float(job.variant.removeprefix("lambda"))
        model = _bcql(scale, job, boundary_weight=lam).learn(scale.steps)
        record["lambda"], record["score"] = lam, _score(model, scale, job.seed)
    elif job.experiment == "attacks":
        record["scores"] = _attack_scores(scale, job)
    else:
        raise ValueError(f"Unknown experiment {job.experiment!r}.")
    record["seconds"] = time.perf_counter() - start
    record["torch_threads"] = th.get_num_threads()
    path = job.path(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    partial.write_text(json.dumps(record, indent=1))
    os.replace(partial, path)
    return record


def _attack_scores(scale: Scale, job: Job) -> dict[str, dict[str, float]]:
    """Model → perturbation name → normalised score, CQL and BCQL (its reference: this CQL) under the sweep."""
    from sb3_bcql import CQL, evaluate_robustness
    from sb3_bcql.wrappers import attack_sweep, dataset_observation_std

    models = _models(scale, job)
    attacker = CQL("MlpPolicy", None, **{**models, "seed": job.seed + ATTACKER_SEED_OFFSET}).learn(scale.steps)
    cql = CQL("MlpPolicy", None, **models).learn(scale.steps)
    bcql = _bcql(scale, job, reference_policy=cql).learn(scale.steps)
    std = dataset_observation_std(models["dataset"])
    sweep = attack_sweep(epsilons=scale.epsilons, attacker=attacker, std=std, seed=job.seed, steps=scale.attack_steps)
    env_id = job.env_id
    scores = {}
    for name, model in (("cql", cql), ("bcql", bcql)):
        result = evaluate_robustness(model, env_id, sweep, n_eval_episodes=scale.episodes, seed=job.seed)
        scores[name] = {perturbation: float(row.mean_normalized) for perturbation, row in result.rows.items()}
    return scores
