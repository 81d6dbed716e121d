"""What the experiments train and measure: the models they share, and one function per experiment.

Models are trained by :func:`cql_model` and :func:`bcql_model` only, and saved under
``<results>/models/<task>/`` with their learning curve. An experiment that needs a model loads it when it is
there and trains (and saves) it otherwise: the same function with the same seed gives the same weights on a CPU,
so a result does not depend on which job ran first, and the ``main`` jobs, listed first, save the models that the
others reuse. Every function returns plain JSON-able data; :mod:`sb3_bcql.reproduce.jobs` writes it.

- ``main`` (paper Table 1): CQL and BCQL (lambda 1, the scale's beta_G, the CQL of the same seed as the reference;
  with the scale's boundary term, and a BCQL per compared term): the normalised score along training, the mean
  absolute action at data states, and BCQL's boundary diagnostics;
- ``lambda`` (Table 3): BCQL's normalised score for a ``boundary_weight`` (0 is CQL exactly, so CQL's score);
- ``beta`` (Table 2): the generator alone, fitted with that reference for a ``beta_G``: the KL divergence of the
  boundary states from the data, the reference policy's entropy on them and on data states, and the generator's
  diagnostics along its fit (how many steps it needs);
- ``robustness``: CQL and BCQL (and the BCQL of each compared estimator) under random observation noise,
  initial-state noise and velocity pushes;
- ``attacks``: CQL and BCQL (and the BCQL of each compared estimator) under RORL's attacks (random, action-diff,
  min-Q) across epsilon, one shared attacker (a CQL of its own seed) judging all; and each model's mean absolute
  action at data states and at the states each attack makes of them at the largest epsilon;
- ``estimators``: what each form of the boundary term does to a trained policy: a BCQL started from the saved CQL
  of its seed (its reference too) and trained ``check_steps`` steps, its entropy against the reference's at the
  boundary states and at data states, and how far its actions at data states moved from the CQL's;
- ``ood``: the policy's entropy as a flag of states outside the data: its AUROC for telling data states from
  another policy's states (the ``ood_level`` data of the env) and from noised data states, per main model;
- ``coverage``: a dataset with a hole (:func:`~sb3_bcql.datasets.cut_coverage_hole`), a CQL and a BCQL per seed
  trained on it, each evaluated from the env's own starts and from starts inside the hole
  (:class:`~sb3_bcql.evaluation.InitialStateShift`).

A job's scale is the scale as its task runs it (:meth:`~sb3_bcql.reproduce.scales.Scale.for_task`).
"""

from __future__ import annotations

import functools
import json
import pathlib
from typing import Any

import numpy as np

from sb3_bcql.bcql.bcql import BCQL
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.save_util import write_json
from sb3_bcql.cql.cql import CQL
from sb3_bcql.evaluation.robustness import evaluate_robustness
from sb3_bcql.evaluation.scores import evaluate_normalized
from sb3_bcql.reproduce.scales import Scale, dataset_id

#: the seed of the shared attacker is the job's seed plus this
ATTACKER_SEED_OFFSET = 1000
#: a learning curve: ``[(gradient steps, normalised score), ...]``
Curve = list[tuple[int, float]]


def model_settings(scale: Scale, env_id: str, level: str, seed: int) -> dict[str, Any]:
    """The keyword arguments every CQL and BCQL of the scale takes."""
    return {
        "dataset": dataset_id(scale, env_id, level),
        "seed": seed,
        "batch_size": scale.batch_size,
        "policy_kwargs": {"net_arch": list(scale.net_arch)},
    }


def model_score(model: Any, scale: Scale, seed: int) -> float:
    """The mean D4RL-normalised score of ``scale.episodes`` episodes, the first reset seeded with ``seed``."""
    return _known(evaluate_normalized(model, n_eval_episodes=scale.episodes, seed=seed).mean_normalized)


def _known(score: float | None) -> float:
    assert score is not None, "the scale's datasets record their reference scores"
    return float(score)


def train_with_curve(model: Any, scale: Scale, steps: int, seed: int) -> Curve:
    """Train ``model`` for ``steps`` gradient steps, evaluating every ``scale.eval_every`` steps and at the end."""
    every = scale.eval_every or steps
    curve: Curve = []
    while model.num_timesteps < steps:
        model.learn(min(every, steps - model.num_timesteps), reset_num_timesteps=False)
        curve.append((int(model.num_timesteps), model_score(model, scale, seed)))
    return curve


def _saved_model(cls: type[OfflineAlgorithm], path: pathlib.Path, dataset: str, train: Any) -> tuple[Any, Curve]:
    """The model saved at ``path`` (with its dataset attached) and its curve, or ``train()``'s, saved there."""
    curve_path = path.with_suffix(".curve.json")
    if path.is_file() and curve_path.is_file():
        return cls.load(path, dataset=dataset), [tuple(point) for point in json.loads(curve_path.read_text())]
    model, curve = train()
    model.save(path)  # atomic; then the curve, whose presence says the pair is complete
    write_json(curve_path, curve, indent=None)
    return model, curve


def _model_path(results: pathlib.Path, env_id: str, level: str, name: str) -> pathlib.Path:
    return results / "models" / f"{env_id}-{level}" / f"{name}.zip"


def cql_model(
    scale: Scale, results: pathlib.Path, env_id: str, level: str, seed: int, steps: int | None = None
) -> tuple[Any, Curve]:
    """The CQL of ``seed`` trained ``steps`` (default ``scale.steps``) gradient steps, and its curve."""
    steps = scale.steps if steps is None else steps
    settings = model_settings(scale, env_id, level, seed)

    def train() -> tuple[Any, Curve]:
        model = CQL("MlpPolicy", None, **settings)
        return model, train_with_curve(model, scale, steps, seed)

    path = _model_path(results, env_id, level, f"cql-steps{steps}-seed{seed}")
    return _saved_model(CQL, path, settings["dataset"], train)


def bcql_model(
    scale: Scale,
    results: pathlib.Path,
    env_id: str,
    level: str,
    seed: int,
    boundary_weight: float = 1.0,
    beta: float | str | None = None,
    fit_only: bool = False,
    estimator: str | None = None,
) -> tuple[Any, Curve]:
    """The BCQL of ``seed`` (its reference: the CQL of ``seed`` trained ``scale.reference_steps`` steps), and its
    curve. ``beta``: beta_G (default: the scale's, a value or ``"auto"``). ``boundary_weight=0`` is CQL exactly (the
    same seed gives the same weights), so it is that CQL;
    ``fit_only``: the generator fitted, no RL step taken, not saved (Table 2's runs); ``estimator``: the entropy
    estimator of its boundary term and of its generator (default: the scale's)."""
    if boundary_weight == 0 and not fit_only:
        return cql_model(scale, results, env_id, level, seed)
    estimator = scale.estimator if estimator is None else estimator
    beta = scale.beta if beta is None else beta
    settings = model_settings(scale, env_id, level, seed)

    def build() -> Any:  # the reference is obtained only for a model to train (a saved BCQL holds its own)
        reference, _ = cql_model(scale, results, env_id, level, seed, scale.reference_steps)
        return BCQL(
            "MlpPolicy", None, reference_policy=reference, boundary_weight=boundary_weight,
            boundary_entropy_estimator=estimator, generator_kwargs={"entropy_weight": beta},
            generator_steps=scale.generator_steps, **settings,
        )  # fmt: skip

    if fit_only:
        model = build()
        model.fit_boundary_generator()
        return model, []

    def train() -> tuple[Any, Curve]:
        model = build()
        fit_generator(model, results, env_id, level, seed, beta)
        return model, train_with_curve(model, scale, scale.steps, seed)

    name = f"bcql-{estimator}-lambda{boundary_weight:g}-beta{_beta_label(beta)}-seed{seed}"
    path = _model_path(results, env_id, level, name)
    return _saved_model(BCQL, path, settings["dataset"], train)


def _beta_label(beta: float | str) -> str:
    return beta if isinstance(beta, str) else f"{beta:g}"


def fit_generator(model: BCQL, results: pathlib.Path, env_id: str, level: str, seed: int, beta: float | str) -> None:
    """Fit ``model``'s boundary generator, or load the fit an earlier job saved for the same task, seed and beta_G
    (under ``<results>/models/<task>/``). Every BCQL of a task and seed has the same reference (the CQL of the seed),
    data and generator settings, and a fit is deterministic on a CPU and leaves the model's RNG streams untouched,
    so the loaded weights (and the generator's noise stream, saved with them) are what fitting again would give,
    for a fraction of the time: ``"auto"`` fits up to six generators."""
    import os

    import torch as th

    path = _model_path(results, env_id, level, f"generator-beta{_beta_label(beta)}-seed{seed}").with_suffix(".pt")
    if path.is_file():
        model.generator.load_state_dict(th.load(path, map_location=model.device, weights_only=True))
        model.generator.requires_grad_(False)
        return
    model.fit_boundary_generator()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}")
    th.save(model.generator.state_dict(), partial)
    os.replace(partial, path)  # whole or not at all


def data_states(scale: Scale, env_id: str, level: str, seed: int) -> np.ndarray:
    """``scale.diagnostic_states`` observations of the task's dataset (of ``level``), drawn with ``seed``, raw
    units."""
    import minari

    dataset = minari.load_dataset(dataset_id(scale, env_id, level))
    observations = np.concatenate([episode.observations[:-1] for episode in dataset.iterate_episodes()])
    rows = np.random.default_rng(seed).integers(len(observations), size=scale.diagnostic_states)
    return observations[rows].astype(np.float64)


def mean_abs_action(model: Any, observations: np.ndarray) -> float:
    """The mean absolute deterministic action (scaled to [-1, 1]) of ``model`` at ``observations``: how far from 0
    a policy acts (an entropy term that pulls the policy's mean toward 0 makes it smaller)."""
    actions, _ = model.predict(observations, deterministic=True)
    return float(np.abs(model.policy.scale_action(np.asarray(actions))).mean())


def run_main(scale: Scale, results: pathlib.Path, env_id: str, level: str, estimator: str | None, seed: int) -> dict:
    """Table 1: ``estimator`` ``None`` (CQL) or BCQL's entropy estimator: the final score, the curve, the mean
    absolute action at data states, BCQL's boundary diagnostics."""
    states = data_states(scale, env_id, level, seed)
    if estimator is None:
        model, curve = cql_model(scale, results, env_id, level, seed)
        return {"score": curve[-1][1], "curve": curve, "mean_abs_action": mean_abs_action(model, states)}
    model, curve = bcql_model(scale, results, env_id, level, seed, estimator=estimator)
    diagnostics = model.boundary_diagnostics(n_states=scale.diagnostic_states)
    return {
        "score": curve[-1][1], "curve": curve, "estimator": estimator,
        "mean_abs_action": mean_abs_action(model, states), "diagnostics": diagnostics,
    }  # fmt: skip


def run_lambda(scale: Scale, results: pathlib.Path, env_id: str, level: str, boundary_weight: float, seed: int) -> dict:
    """Table 3: BCQL's final score with ``boundary_weight`` (the scale's beta_G)."""
    _, curve = bcql_model(scale, results, env_id, level, seed, boundary_weight=boundary_weight)
    return {"lambda": boundary_weight, "score": curve[-1][1]}


def run_beta(scale: Scale, results: pathlib.Path, env_id: str, level: str, beta: float, seed: int) -> dict:
    """Table 2: the boundary diagnostics of the generator fitted with ``beta_G = beta``."""
    model, _ = bcql_model(scale, results, env_id, level, seed, beta=beta, fit_only=True)
    return {
        "beta": beta,
        "diagnostics": model.boundary_diagnostics(n_states=scale.diagnostic_states),
        "fit_history": getattr(model.generator, "fit_history", []),
    }


def random_perturbations(scale: Scale, std: Any, seed: int) -> dict[str, Any]:
    """``"none"`` (the unperturbed env) and ``"<kind> <strength>"`` for each kind (``obs``, ``init``, ``push``)
    and non-zero strength of the scale."""
    from sb3_bcql.evaluation import InitialStateNoise, ObservationNoise, RandomPush

    kinds = {
        "obs": (scale.obs_noise, lambda s: functools.partial(ObservationNoise, scale=s, std=std, seed=seed)),
        "init": (scale.init_noise, lambda s: functools.partial(InitialStateNoise, qpos_scale=s, seed=seed)),
        "push": (scale.pushes, lambda s: functools.partial(RandomPush, scale=s, probability=0.05, seed=seed)),
    }
    sweep: dict[str, Any] = {"none": None}
    for kind, (strengths, make) in kinds.items():
        sweep.update({f"{kind} {s:g}": make(s) for s in strengths if s > 0})
    return sweep


def _scores_under(models: dict[str, Any], env_id: str, perturbations: dict, scale: Scale, seed: int) -> dict:
    """Model name → perturbation name → mean normalised score."""
    scores = {}
    for name, model in models.items():
        result = evaluate_robustness(model, env_id, perturbations, n_eval_episodes=scale.episodes, seed=seed)
        scores[name] = {perturbation: _known(row.mean_normalized) for perturbation, row in result.rows.items()}
    return scores


def _main_models(
    scale: Scale, results: pathlib.Path, env_id: str, level: str, seed: int, compared: bool = False
) -> dict[str, Any]:
    """The main CQL and BCQL, by the names of their variants (``compared``: with the compared estimators' BCQLs)."""
    models = {
        "cql": cql_model(scale, results, env_id, level, seed)[0],
        "bcql": bcql_model(scale, results, env_id, level, seed)[0],
    }
    for estimator in scale.compared_estimators if compared else ():
        models[f"bcql-{estimator}"] = bcql_model(scale, results, env_id, level, seed, estimator=estimator)[0]
    return models


def run_robustness(scale: Scale, results: pathlib.Path, env_id: str, level: str, seed: int) -> dict:
    """The main CQL and BCQL under observation noise, initial-state noise and pushes."""
    from sb3_bcql.evaluation import dataset_observation_std

    models = _main_models(scale, results, env_id, level, seed, compared=True)
    std = dataset_observation_std(dataset_id(scale, env_id, level))
    return {"scores": _scores_under(models, env_id, random_perturbations(scale, std, seed), scale, seed)}


def run_attacks(scale: Scale, results: pathlib.Path, env_id: str, level: str, seed: int) -> dict:
    """The main CQL and BCQLs under RORL's attack sweep, one CQL of seed ``seed + 1000`` attacking all; and their
    mean absolute actions at data states and at the attacked states of each attack at the largest epsilon."""
    import gymnasium as gym

    from sb3_bcql.evaluation import attack_sweep, dataset_observation_std
    from sb3_bcql.evaluation.attacks import ATTACKS, AdversarialObservation

    models = _main_models(scale, results, env_id, level, seed, compared=True)
    attacker, _ = cql_model(scale, results, env_id, level, seed + ATTACKER_SEED_OFFSET)
    std = dataset_observation_std(dataset_id(scale, env_id, level))
    sweep = attack_sweep(epsilons=scale.epsilons, attacker=attacker, std=std, seed=seed, steps=scale.attack_steps)
    states = data_states(scale, env_id, level, seed)
    epsilon = max(scale.epsilons)
    actions: dict[str, dict[str, float]] = {}
    env = gym.make(env_id)  # gives the attacks their observation space; never stepped
    for name, model in models.items():
        actions[name] = {"data": mean_abs_action(model, states)}
        for attack in ATTACKS if epsilon > 0 else ():
            wrapper = AdversarialObservation(
                env, attacker, epsilon, attack, std=std, steps=scale.attack_steps, seed=seed, victim=model
            )
            attacked = states + wrapper.choose_delta(states)
            actions[name][f"{attack} {epsilon:g}"] = mean_abs_action(model, attacked)
    env.close()
    return {"scores": _scores_under(models, env_id, sweep, scale, seed), "mean_abs_action": actions}


# ---------------------------------------------------------------------- the estimator check
def run_estimators(scale: Scale, results: pathlib.Path, env_id: str, level: str, estimator: str, seed: int) -> dict:
    """A BCQL with the boundary term ``estimator``, started from the weights of the saved CQL of ``seed`` (its
    reference too) and trained ``scale.check_steps`` steps: its boundary diagnostics, its score, and the mean
    absolute change of its deterministic actions at data states from the CQL's (scaled to [-1, 1])."""
    import torch as th

    reference, _ = cql_model(scale, results, env_id, level, seed, scale.reference_steps)
    model = BCQL(
        "MlpPolicy", None, reference_policy=reference, boundary_entropy_estimator=estimator,
        generator_kwargs={"entropy_weight": scale.beta}, generator_steps=scale.generator_steps,
        **model_settings(scale, env_id, level, seed),
    )  # fmt: skip
    fit_generator(model, results, env_id, level, seed, scale.beta)
    model.policy.load_state_dict(reference.policy.state_dict())
    if model.log_ent_coef is not None and reference.log_ent_coef is not None:  # a learned temperature: the CQL's
        with th.no_grad():
            model.log_ent_coef.copy_(reference.log_ent_coef)
    model.learn(scale.check_steps)
    states = data_states(scale, env_id, level, seed)
    before = reference.policy.scale_action(reference.predict(states, deterministic=True)[0])
    after = model.policy.scale_action(model.predict(states, deterministic=True)[0])
    return {
        "estimator": estimator,
        "score": model_score(model, scale, seed),
        "reference_score": model_score(reference, scale, seed),
        "action_change": float(np.abs(after - before).mean()),
        "diagnostics": model.boundary_diagnostics(n_states=scale.diagnostic_states),
    }


# ---------------------------------------------------------------------- entropy as a flag of states off the data
def policy_entropies(model: Any, observations: np.ndarray) -> np.ndarray:
    """The entropy of ``model``'s squashed action distribution at each of ``observations`` (raw units), by
    quadrature."""
    import torch as th

    from sb3_bcql.bcql.generators import squashed_entropy
    from sb3_bcql.common.policies import NormalizedObservationMixin

    policy = model.policy
    with th.no_grad():
        states = th.as_tensor(observations, dtype=th.float32, device=model.device)
        if isinstance(policy, NormalizedObservationMixin):
            states = policy.obs_normalizer(states)
        mean, log_std, _ = policy.actor.get_action_dist_params(states)
        return squashed_entropy(mean, log_std).cpu().numpy().astype(np.float64)


def auroc(positives: np.ndarray, negatives: np.ndarray) -> float:
    """The area under the ROC curve of a score that should be higher on ``positives``: the probability that a random
    positive scores above a random negative, ties counting half (the Mann-Whitney statistic)."""
    positives, negatives = np.asarray(positives, dtype=np.float64), np.asarray(negatives, dtype=np.float64)
    above = (positives[:, None] > negatives[None, :]).mean()
    tied = (positives[:, None] == negatives[None, :]).mean()
    return float(above + 0.5 * tied)


def run_ood(scale: Scale, results: pathlib.Path, env_id: str, level: str, seed: int) -> dict:
    """Per main model, the AUROC of its entropy for telling data states from ``scale.ood_level``-level states of the
    env (``"other policy"``) and from the data states noised by ``scale.ood_noise`` dataset std (``"noised"``), and
    its mean entropy on each set."""
    from sb3_bcql.evaluation import dataset_observation_std

    models = _main_models(scale, results, env_id, level, seed, compared=True)
    data = data_states(scale, env_id, level, seed)
    std = dataset_observation_std(dataset_id(scale, env_id, level))
    noise = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x00D,))).standard_normal(data.shape)
    sets = {
        "other policy": data_states(scale, env_id, scale.ood_level, seed),
        "noised": data + scale.ood_noise * std * noise,
    }
    out: dict[str, dict[str, Any]] = {}
    for name, model in models.items():
        on_data = policy_entropies(model, data)
        out[name] = {"entropy data": float(on_data.mean())}
        for kind, states in sets.items():
            entropies = policy_entropies(model, states)
            out[name][f"entropy {kind}"] = float(entropies.mean())
            out[name][f"auroc {kind}"] = auroc(entropies, on_data)
    return {"ood_level": scale.ood_level, "ood_noise": scale.ood_noise, "models": out}


# ---------------------------------------------------------------------- a hole in the data
def run_coverage(
    scale: Scale, results: pathlib.Path, env_id: str, level: str, estimator: str | None, seed: int
) -> dict:
    """``estimator`` ``None`` (CQL) or a BCQL's boundary term, trained on the task's data with a hole (its reference:
    the CQL of the seed on the same data), scored from the env's own starts (``nominal``) and from starts inside the
    hole at each depth of ``scale.coverage_starts`` (``starts``, and their mean as ``shifted``)."""
    import functools

    from sb3_bcql.datasets import coverage_threshold
    from sb3_bcql.evaluation import InitialStateShift

    hole = f"{level}{HOLE_SUFFIX}"
    if estimator is None:
        model, _ = cql_model(scale, results, env_id, hole, seed)
    else:
        model, _ = bcql_model(scale, results, env_id, hole, seed, estimator=estimator)
    dimension, index, side = scale.coverage_cut[f"{env_id}-{level}"]
    data, percentile = dataset_id(scale, env_id, level), scale.coverage_percentile
    threshold = coverage_threshold(data, dimension, percentile if side == "above" else 100.0 - percentile)
    extreme = coverage_threshold(data, dimension, 100.0 if side == "above" else 0.0)
    values = {f"{depth:g}": threshold + depth / 100.0 * (extreme - threshold) for depth in scale.coverage_starts}
    starts = {depth: functools.partial(InitialStateShift, index=index, value=value) for depth, value in values.items()}
    result = evaluate_robustness(model, env_id, {"nominal": None, **starts}, n_eval_episodes=scale.episodes, seed=seed)
    scores = {name: _known(row.mean_normalized) for name, row in result.rows.items()}
    return {
        "estimator": estimator, "threshold": threshold, "nominal": scores["nominal"],
        "shifted": float(np.mean([scores[depth] for depth in values])),
        "starts": {depth: {"value": values[depth], "score": scores[depth]} for depth in values},
    }  # fmt: skip


#: the level suffix of a task's dataset with a coverage hole (``<level>-hole``)
HOLE_SUFFIX = "-hole"
