"""The scales of the reproduction: which tasks, seeds and budgets each runs.

A :class:`Scale` is plain data; the benchmarks in ``benchmarks/`` run single experiments at scales of their own
(``dataclasses.replace`` of one of :data:`SCALES` with their command-line options).
"""

from __future__ import annotations

import dataclasses
from typing import Any

#: the paper's 12 D4RL MuJoCo tasks
PAPER_TASKS = tuple(
    (env_id, level)
    for env_id in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
    for level in ("medium", "medium-replay", "medium-expert", "expert")
)
#: the experiments, in the order their jobs are listed (``main`` first: the others reuse its saved models)
EXPERIMENTS = ("main", "lambda", "beta", "robustness", "attacks")


@dataclasses.dataclass(frozen=True)
class Scale:
    """What a scale runs.

    :param name: the scale's name (``--scale``)
    :param tasks: ``(env id, level)`` pairs; each dataset is ``<namespace>/<env>/<level>-v0``, built by the
        package's builder with ``data_steps`` steps and a ``sac_steps`` SAC behaviour learner where missing
    :param seeds: the seeds of every model (and of its evaluations)
    :param steps: gradient steps of every CQL and BCQL
    :param reference_steps: gradient steps of BCQL's reference, the CQL of the same seed (the paper's
        "pretrained CQL"; when equal to ``steps``, it is the main CQL itself)
    :param generator_steps: ``K``, the generator's training steps
    :param episodes: evaluation episodes per model (and per perturbation)
    :param eval_every: gradient steps between the main models' learning-curve evaluations (``None``: only the
        final one)
    :param lambdas: Table 3's ``boundary_weight`` values (0 is CQL)
    :param betas: Table 2's ``beta_G`` values
    :param diagnostic_states: data states of the boundary diagnostics
    :param epsilons: the attacks' radii, in dataset standard deviations
    :param attack_steps: projected-gradient steps of the action-diff and min-Q attacks
    :param obs_noise: observation-noise scales of the random-perturbation sweep (dataset standard deviations; 0
        in any of the three is the unperturbed env, evaluated once)
    :param init_noise: initial ``qpos``/``qvel`` noise scales of that sweep
    :param pushes: random velocity-push scales of that sweep (probability 0.05 per step)
    :param data_steps: steps of each built dataset
    :param sac_steps: SAC steps of the datasets' behaviour learner (``None``: none needed)
    :param net_arch: hidden layers of every actor and critic
    :param batch_size: batch size of every model
    :param namespace: the datasets' Minari namespace
    :param medium_score: the normalised score the ``medium`` datasets' behaviour checkpoint is chosen nearest
        (``None``: a third of the way to the SAC expert, see :func:`~sb3_bcql.datasets.build_datasets`)
    :param estimator: BCQL's entropy estimator, of its boundary term (Eq. 6) and of its generator (Eq. 4), in
        every experiment (:func:`~sb3_bcql.bcql.generators.policy_entropy`)
    :param compared_estimators: further estimators of a BCQL trained in ``main`` and attacked in ``attacks``
        (variants ``bcql-<estimator>``), to compare with ``estimator``
    :param task_settings: per task name (``<env id>-<level>``), the fields that differ from the scale's for that
        task (``steps``, ``net_arch``, ``data_steps``, ...): a locomotion task needs larger nets and budgets than a
        pendulum (see :meth:`for_task`)
    :param experiments: the experiments this scale runs (of :data:`EXPERIMENTS`)
    """

    name: str
    tasks: tuple[tuple[str, str], ...]
    seeds: tuple[int, ...]
    steps: int
    reference_steps: int
    generator_steps: int
    episodes: int
    eval_every: int | None
    lambdas: tuple[float, ...]
    betas: tuple[float, ...]
    diagnostic_states: int
    epsilons: tuple[float, ...]
    attack_steps: int
    obs_noise: tuple[float, ...]
    init_noise: tuple[float, ...]
    pushes: tuple[float, ...]
    data_steps: int
    sac_steps: int | None
    net_arch: tuple[int, ...]
    batch_size: int
    namespace: str
    medium_score: float | None = None
    estimator: str = "sampled"
    compared_estimators: tuple[str, ...] = ()
    task_settings: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    experiments: tuple[str, ...] = EXPERIMENTS

    def __post_init__(self) -> None:
        from sb3_bcql.bcql.generators import ENTROPY_ESTIMATORS

        unknown = set(self.experiments) - set(EXPERIMENTS)
        if unknown:
            raise ValueError(f"Unknown experiments {sorted(unknown)}: choose from {', '.join(EXPERIMENTS)}.")
        for estimator in (self.estimator, *self.compared_estimators):
            if estimator not in ENTROPY_ESTIMATORS:
                raise ValueError(f"Unknown entropy estimator {estimator!r}: choose from {ENTROPY_ESTIMATORS}.")
        if self.estimator in self.compared_estimators:
            raise ValueError(f"compared_estimators repeats the scale's estimator {self.estimator!r}.")
        fixed = {"name", "tasks", "seeds", "namespace", "task_settings", "experiments", "estimator"}
        changeable = {f.name for f in dataclasses.fields(self)} - fixed
        for task, settings in self.task_settings.items():
            if task not in self.task_names:
                raise ValueError(f"task_settings names {task!r}, which is not a task of the {self.name} scale.")
            wrong = sorted(set(settings) - changeable)
            if wrong:
                raise ValueError(f"task_settings of {task} cannot set {wrong}: it may set {sorted(changeable)}.")

    def for_task(self, env_id: str, level: str) -> Scale:
        """The scale as one task runs it: its fields with that task's :attr:`task_settings` applied."""
        settings = self.task_settings.get(f"{env_id}-{level}", {})
        return dataclasses.replace(self, **settings, task_settings={}) if settings else self

    @property
    def bcql_variants(self) -> dict[str, str]:
        """The main BCQLs by variant name: ``bcql`` (the scale's estimator), ``bcql-<e>`` per compared estimator."""
        return {"bcql": self.estimator, **{f"bcql-{e}": e for e in self.compared_estimators}}

    @property
    def task_names(self) -> list[str]:
        """``<env id>-<level>`` of each task, as the results folders and the report name them."""
        return [f"{env_id}-{level}" for env_id, level in self.tasks]


#: Hopper at the cpu scale: 100k steps of data from the checkpoint of a 150k-step SAC nearest a normalised 40
HOPPER_CPU: dict[str, Any] = dict(
    data_steps=100_000,
    sac_steps=150_000,
    medium_score=40.0,
    steps=20_000,
    reference_steps=20_000,
    eval_every=5000,
)

SCALES = {
    # the tests' scale: seconds (random data needs no SAC: InvertedPendulum's references are known)
    "tiny": Scale(
        "tiny", (("InvertedPendulum-v5", "random"),), (0, 1), steps=30, reference_steps=30, generator_steps=10,
        episodes=1, eval_every=15, lambdas=(0.0, 0.5, 1.0), betas=(1.0, 2.0), diagnostic_states=256,
        epsilons=(0.0, 0.3), attack_steps=2, obs_noise=(0.0, 0.3), init_noise=(0.0, 0.1), pushes=(0.0, 1.0),
        data_steps=1000, sac_steps=None, net_arch=(16, 16), batch_size=64, namespace="reproduce-tiny",
        estimator="squashed", compared_estimators=("sampled",),
        task_settings={"InvertedPendulum-v5-random": {"generator_steps": 12}},
    ),
    # two pendulum tasks and Hopper on 2 CPU cores; Hopper's medium data at D4RL's medium level (a SAC checkpoint
    # scoring about 40), with larger budgets (task_settings)
    "cpu": Scale(
        "cpu",
        (("InvertedPendulum-v5", "medium"), ("InvertedDoublePendulum-v5", "medium"), ("Hopper-v5", "medium")),
        (0, 1, 2),
        steps=4000, reference_steps=4000, generator_steps=5000, episodes=5, eval_every=2000,
        lambdas=(0.0, 0.5, 1.0, 1.5), betas=(0.2, 0.5, 1.0, 2.0), diagnostic_states=2048,
        epsilons=(0.0, 0.1, 0.2, 0.3), attack_steps=5, obs_noise=(0.0, 0.1, 0.3, 1.0),
        init_noise=(0.0, 0.05, 0.1, 0.2), pushes=(0.0, 0.5, 1.0, 2.0), data_steps=10_000, sac_steps=10_000,
        net_arch=(64, 64), batch_size=256, namespace="reproduce-cpu", estimator="squashed",
        compared_estimators=("sampled",),
        task_settings={"Hopper-v5-medium": HOPPER_CPU},
    ),
    # the paper's protocol: 12 D4RL-style tasks, 1M steps, 4 seeds (GPU-sized: 48+ GPU-hours)
    "paper": Scale(
        "paper", PAPER_TASKS, (0, 1, 2, 3), steps=1_000_000, reference_steps=100_000, generator_steps=5000,
        episodes=10, eval_every=100_000, lambdas=(0.0, 0.5, 1.0, 1.5), betas=(0.2, 0.5, 1.0, 2.0),
        diagnostic_states=4096, epsilons=(0.0, 0.05, 0.1, 0.15, 0.2, 0.3), attack_steps=10,
        obs_noise=(0.0, 0.1, 0.3, 1.0), init_noise=(0.0, 0.05, 0.1, 0.2), pushes=(0.0, 0.5, 1.0, 2.0),
        data_steps=1_000_000, sac_steps=1_000_000, net_arch=(256, 256, 256), batch_size=256, namespace="local",
    ),
}  # fmt: skip


def dataset_id(scale: Scale, env_id: str, level: str) -> str:
    """The Minari id of the scale's ``level`` data of ``env_id``."""
    from sb3_bcql.datasets.builder import default_dataset_id

    return default_dataset_id(env_id, level, namespace=scale.namespace)
