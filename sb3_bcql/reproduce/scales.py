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
EXPERIMENTS = ("main", "lambda", "beta", "robustness", "attacks", "estimators", "ood", "coverage")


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
    :param beta: beta_G of every BCQL but those of Table 2's sweep: a value, or ``"auto"``, the paper's rule (the
        smallest value of its Table 2 grid that makes the reference less certain at the boundary states than at data
        states, :class:`~sb3_bcql.bcql.generators.BoundaryStateGenerator`)
    :param estimator: the form of BCQL's boundary term (Eq. 6, ``boundary_entropy_estimator``) in every experiment;
        the generator (Eq. 4) climbs the reference's squashed entropy by quadrature whatever it is
    :param compared_estimators: further forms of a BCQL trained in ``main``, perturbed in ``robustness``, attacked in
        ``attacks`` and judged in ``ood`` and ``coverage`` (variants ``bcql-<estimator>``), beside ``estimator``
    :param checked_estimators: the forms the ``estimators`` experiment compares, each a BCQL started from the weights
        of the saved CQL of its seed (its reference) and trained ``check_steps`` steps
    :param check_steps: gradient steps of each BCQL of the ``estimators`` experiment
    :param ood_level: the level of the task's env whose states are "another policy's data" in ``ood``
    :param ood_noise: the noise of the noised data states in ``ood``, in dataset standard deviations
    :param coverage_seeds: the seeds of the ``coverage`` experiment (paired: a CQL and a BCQL each)
    :param coverage_cut: per task name, ``(observation coordinate, its joint position index, side)`` of the
        ``coverage`` experiment: the data's states at the ``side`` end (``"above"`` or ``"below"``) of that
        coordinate are removed, ``coverage_percentile`` percent kept (:func:`~sb3_bcql.datasets.cut_coverage_hole`),
        and the shifted evaluations start with that joint at each of ``coverage_starts`` percent of the way from the
        threshold to the data's extreme value of the coordinate on that side (inside the hole); a task without an
        entry has no ``coverage`` jobs. Cut where the env's own starts are well inside the data
    :param coverage_percentile: the share of the states the cut keeps, in percent
    :param coverage_starts: where the shifted starts lie in the hole (0: at the threshold, 100: at the data's
        extreme); the claim reads the mean score over them, so that no single depth decides (a start too deep
        fails every model alike)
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
    beta: float | str = "auto"
    estimator: str = "sampled"
    compared_estimators: tuple[str, ...] = ()
    checked_estimators: tuple[str, ...] = ("sampled", "matched", "quadrature", "squashed")
    check_steps: int = 1000
    ood_level: str = "random"
    ood_noise: float = 1.0
    coverage_seeds: tuple[int, ...] = tuple(range(8))
    coverage_cut: dict[str, tuple[int, int, str]] = dataclasses.field(default_factory=dict)
    coverage_percentile: float = 80.0
    coverage_starts: tuple[float, ...] = (0.0, 10.0, 25.0, 50.0)
    task_settings: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    experiments: tuple[str, ...] = EXPERIMENTS

    def __post_init__(self) -> None:
        from sb3_bcql.bcql.generators import BOUNDARY_TERMS

        unknown = set(self.experiments) - set(EXPERIMENTS)
        if unknown:
            raise ValueError(f"Unknown experiments {sorted(unknown)}: choose from {', '.join(EXPERIMENTS)}.")
        for estimator in (self.estimator, *self.compared_estimators, *self.checked_estimators):
            if estimator not in BOUNDARY_TERMS:
                raise ValueError(f"Unknown boundary term {estimator!r}: choose from {BOUNDARY_TERMS}.")
        wrong = sorted(set(self.coverage_cut) - set(self.task_names))
        if wrong:
            raise ValueError(f"coverage_cut names {wrong}, which are not tasks of the {self.name} scale.")
        if self.estimator in self.compared_estimators:
            raise ValueError(f"compared_estimators repeats the scale's estimator {self.estimator!r}.")
        fixed = {"name", "tasks", "seeds", "namespace", "task_settings", "experiments", "estimator", "coverage_cut"}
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
        estimator="sampled", compared_estimators=("matched",), checked_estimators=("sampled", "matched"),
        check_steps=10, coverage_seeds=(0, 1), coverage_cut={"InvertedPendulum-v5-random": (0, 0, "above")},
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
        net_arch=(64, 64), batch_size=256, namespace="reproduce-cpu", estimator="sampled",
        compared_estimators=("matched",), coverage_cut={"InvertedPendulum-v5-medium": (1, 1, "below")},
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
