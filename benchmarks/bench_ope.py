"""Off-policy evaluation: does fitted Q evaluation rank policies as their true returns do?

On each task (a locally built D4RL-style ``medium`` dataset), a set of policies of spread quality: an untrained
CQL, CQL checkpoints along one run, BC policies of two lengths, a BCQL, and SAC checkpoints trained online. Each
is rolled out in the env (its true discounted return with FQE's ``gamma``, rolled out long enough that the tail
weighs less than 1e-3, and its undiscounted normalised score over the env's own episode length), and valued from
the dataset alone in these ways:

- **FQE** (:class:`sb3_bcql.FQE`, one per policy, the same seed), for each setting given (learning rate and
  target update interval: with a target copied every ``k`` steps, ``n`` steps back up the reward ``n / k`` times,
  and a value of horizon ``1 / (1 - gamma)`` needs a few times that many);
- **the model-based estimate** (:func:`sb3_bcql.evaluation.ope.model_based_estimate`): one
  :class:`~sb3_bcql.evaluation.ope.DynamicsEnsemble` fitted on the data per task (``--model-steps``), every policy
  rolled out through it from the data's initial states;
- **importance sampling** (``--importance``): per-decision weighted importance sampling (WIS) and weighted doubly
  robust (DR, its ``Q`` an FQE of the stochastic policy at the first FQE setting), with the behaviour policy fitted
  to the data once per task; they value the *stochastic* policies, so they are judged against those policies'
  rolled-out truth (10 rollouts sampling their actions), the others against the deterministic policies';
- **the policy's own critic**: ``min_i Q_i(s_0, pi(s_0))`` of the model's critics at the data's initial states
  (the untrained critics of BC and of the untrained CQL included: that is what a user without FQE would have);
- **the dataset's average discounted return** (one value for every policy: a guess of the value, no ranking).

Per estimator: the Spearman rank correlation with the true discounted return and with the true score, regret@1
(the best policy's true score minus that of the policy the estimator ranks first; beside it the expected regret
of a uniformly random choice), and the mean absolute error of the value, each with a 95% bootstrap interval over
the policies (the candidates resampled with replacement, as the Deep OPE benchmark reports them).

``--report-from results/ope_<tag>.json`` writes the report of an earlier run again from its records (nothing is
trained), with the intervals.

Run: ``python benchmarks/bench_ope.py [--tasks InvertedPendulum-v5:medium Pendulum-v1:medium]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
import warnings
from statistics import NormalDist

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import SMALL_TASK_MODEL, WORK, run_tasks, task_dataset, write_results  # noqa: E402

ESTIMATORS = ("model-based", "model-based, 90% lower bound", "WIS", "DR", "own critic", "data's average")
#: the estimators of the stochastic policies' values, judged against their rolled-out truth
STOCHASTIC = ("WIS", "DR")
#: the standard normal quantile of the model-based lower bound's confidence (select_policy's default, 0.9)
LOWER_BOUND_Z = NormalDist().inv_cdf(0.9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["InvertedPendulum-v5:medium", "Pendulum-v1:medium"])
    parser.add_argument("--cql-checkpoints", type=int, nargs="+", default=[250, 1000, 3000, 6000])
    parser.add_argument("--bc-steps", type=int, nargs="+", default=[200, 2000])
    parser.add_argument("--bcql-steps", type=int, default=3000)
    parser.add_argument("--sac-checkpoints", type=int, nargs="+", default=[1000, 5000])
    parser.add_argument("--fqe-steps", type=int, default=10_000)
    parser.add_argument(
        "--fqe-variants", nargs="+", default=["1e-3:10", "1e-4:10"],
        help="FQE settings to compare, each LEARNING_RATE:TARGET_UPDATE_INTERVAL[:noclip] (noclip: clip_target=False)",
    )  # fmt: skip
    parser.add_argument("--model-steps", type=int, default=10_000, help="gradient steps of the dynamics ensemble")
    parser.add_argument("--importance", action="store_true", help="add WIS and DR (an FQE more per policy)")
    parser.add_argument("--behaviour-steps", type=int, default=5000, help="steps of the fitted behaviour policy")
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--tag", default="", help="suffix of the results files")
    parser.add_argument("--report-from", default=None, help="an earlier run's results JSON: write its report again")
    args = parser.parse_args()
    if args.report_from is not None:
        import json

        earlier = json.loads(pathlib.Path(args.report_from).read_text())
        run = earlier.get("run") or {key: earlier[key] for key in ("command", "when", "machine")}  # the measurement
        report(earlier["results"], argparse.Namespace(**earlier["args"]), run)
        return
    run_tasks(args, run_task, report)


def candidates(env_id: str, dataset: str, args: argparse.Namespace) -> dict:
    """Name → model, of spread quality, every one seeded with 0."""
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger

    from sb3_bcql import BCQL, CQL
    from sb3_bcql.common.behaviour_cloning import train_bc

    folder = WORK / "ope" / env_id
    models: dict = {"CQL, untrained": CQL("MlpPolicy", None, dataset=dataset, seed=0, **SMALL_TASK_MODEL)}
    cql = CQL("MlpPolicy", None, dataset=dataset, seed=0, **SMALL_TASK_MODEL)
    for steps in sorted(args.cql_checkpoints):
        cql.learn(steps - cql.num_timesteps, reset_num_timesteps=False)
        cql.save(folder / f"cql_{steps}")
        models[f"CQL, {steps} steps"] = CQL.load(folder / f"cql_{steps}")
    for steps in args.bc_steps:
        bc = CQL("MlpPolicy", None, dataset=dataset, seed=0, **SMALL_TASK_MODEL)
        train_bc(bc.policy, bc.replay_buffer, steps, bc.batch_size, 0, Logger(None, []))
        models[f"BC, {steps} steps"] = bc
    bcql = BCQL("MlpPolicy", None, dataset=dataset, seed=0, reference_policy=cql, generator_steps=500,
                **SMALL_TASK_MODEL)  # fmt: skip
    bcql.learn(args.bcql_steps)
    models[f"BCQL, {args.bcql_steps} steps"] = bcql
    sac = SAC("MlpPolicy", gym.make(env_id), seed=0, learning_starts=500, device="cpu",
              policy_kwargs=SMALL_TASK_MODEL["policy_kwargs"])  # fmt: skip
    for steps in sorted(args.sac_checkpoints):
        sac.learn(steps - sac.num_timesteps, reset_num_timesteps=False)
        sac.save(folder / f"sac_{steps}")
        models[f"SAC online, {steps} env steps"] = SAC.load(folder / f"sac_{steps}", device="cpu")
    return models


def rollout_truth(model, env_id: str, gamma: float, episodes: int, ref_scores, deterministic: bool = True):
    """``(mean discounted return, mean normalised score)`` of ``episodes`` episodes (``deterministic=False``: the
    policy's actions sampled, with the model's own seeded random streams)."""
    import gymnasium as gym

    from sb3_bcql.common.data import normalized_score

    limit = gym.spec(env_id).max_episode_steps or 1000
    horizon = max(limit, int(np.ceil(np.log(1e-3) / np.log(gamma))))  # gamma^horizon < 1e-3
    env = gym.make(env_id, max_episode_steps=horizon)
    discounted, returns = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        value = total = 0.0
        for t in range(horizon):
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, reward, terminated, truncated, _ = env.step(action)
            value += gamma**t * float(reward)
            total += float(reward) if t < limit else 0.0
            if terminated or truncated:
                break
        discounted.append(value)
        returns.append(total)
    return float(np.mean(discounted)), float(np.mean(normalized_score(np.array(returns), ref_scores)))


def own_critic_value(model, dataset) -> float:
    """``mean_starts min_i Q_i(s_0, pi(s_0))`` of the model's own critics."""
    import torch as th

    starts = np.stack([episode.observations[0] for episode in dataset.iterate_episodes()]).astype(np.float32)
    policy = model.policy
    with th.no_grad():
        obs, _ = policy.obs_to_tensor(starts)
        actions = policy._predict(obs, deterministic=True)
        q = th.cat(model.critic(obs, actions), dim=1).min(dim=1).values
    return float(q.mean())


def spearman(x, y) -> float:
    """Spearman's rank correlation (average ranks for ties)."""

    def ranks(values):
        values = np.asarray(values, dtype=np.float64)
        order = values.argsort()
        rank = np.empty(len(values))
        rank[order] = np.arange(len(values))
        for value in np.unique(values):
            tied = values == value
            rank[tied] = rank[tied].mean()
        return rank

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def run_task(env_id: str, level: str, args: argparse.Namespace) -> dict:
    import minari

    from sb3_bcql import FQE
    from sb3_bcql.evaluation.ope import DynamicsEnsemble, importance_estimate, model_based_estimate
    from sb3_bcql.evaluation.ope.importance import fitted_behaviour

    dataset_id = task_dataset(env_id, level)
    dataset = minari.load_dataset(dataset_id)
    start = time.perf_counter()
    models = candidates(env_id, dataset_id, args)
    train_seconds = time.perf_counter() - start
    ref_scores = models["CQL, untrained"].ref_scores
    tic = time.perf_counter()
    dynamics = DynamicsEnsemble(dataset_id, seed=0).learn(args.model_steps)
    model_seconds = time.perf_counter() - tic
    behaviour = fitted_behaviour(dataset_id, args.behaviour_steps, 0) if args.importance else None
    rows = {}
    for name, model in models.items():
        discounted, score = rollout_truth(model, env_id, args.gamma, args.episodes, ref_scores)
        row = {"true_discounted": discounted, "true_score": score, "own critic": own_critic_value(model, dataset)}
        valued = model_based_estimate(model, dynamics, gamma=args.gamma)
        row["model-based"], row["model-based std"] = valued.initial_value, valued.initial_value_std
        if args.importance:
            import torch as th

            th.manual_seed(0)  # the sampled rollouts' draws
            row["true_discounted_stochastic"], row["true_score_stochastic"] = rollout_truth(
                model, env_id, args.gamma, args.episodes, ref_scores, deterministic=False
            )
            lr, interval, *_ = args.fqe_variants[0].split(":")
            settings = {"learning_rate": float(lr), "target_update_interval": int(interval)}
            stochastic = FQE(model, dataset_id, seed=0, gamma=args.gamma, deterministic=False, **settings)
            stochastic.learn(args.fqe_steps)
            for method, key in (("wis", "WIS"), ("dr", "DR")):
                found = importance_estimate(model, dataset_id, method, behaviour=behaviour, gamma=args.gamma,
                                            fqe=stochastic if method == "dr" else None, seed=0)  # fmt: skip
                row[key], row[f"{key} ess"] = found.initial_value, found.effective_sample_size
        for variant in args.fqe_variants:
            lr, interval, *clip = variant.split(":")
            tic = time.perf_counter()
            settings = {"learning_rate": float(lr), "target_update_interval": int(interval)}
            fqe = FQE(model, dataset_id, seed=0, gamma=args.gamma, clip_target=clip != ["noclip"], **settings)
            fqe.learn(args.fqe_steps)
            estimate = fqe.estimate()
            key = fqe_name(variant)
            row[key] = estimate.initial_value
            row[f"{key} std"] = estimate.initial_value_std
            row[f"{key} bellman"] = estimate.bellman_error
            row[f"{key} in range"] = estimate.in_range
            row[f"{key} seconds"] = time.perf_counter() - tic
            row["data's average"] = estimate.data_value
        rows[name] = row
        print(env_id, name, {k: round(v, 3) for k, v in row.items() if isinstance(v, float)}, flush=True)
    return {"dataset": dataset_id, "rows": rows, "train_seconds": train_seconds, "ref_scores": list(ref_scores),
            "model_seconds": model_seconds, "model_error": dynamics.model_error()}  # fmt: skip


def fqe_name(variant: str) -> str:
    lr, interval, *clip = variant.split(":")
    return f"FQE lr {float(lr):g}, target every {int(interval)}" + (", unclipped" if clip == ["noclip"] else "")


def trusted(rows: dict, estimator: str) -> list[str]:
    """The candidates whose fit ``select_policy`` trusts (``mark_diverged``'s rule at its default
    ``max_bellman_ratio``), best estimated first."""
    from sb3_bcql.evaluation.ope.fqe import FQEEstimate
    from sb3_bcql.evaluation.ope.selection import RankedPolicy, mark_diverged

    ranked = []
    for name, row in rows.items():
        low, high = (-np.inf, np.inf) if row.get(f"{estimator} in range", True) else (np.inf, np.inf)
        estimate = FQEEstimate(
            row[estimator], 0.0, row[f"{estimator} bellman"], None, None, 0.0, 0, 0, 0.0, (low, high)
        )
        ranked.append(RankedPolicy(name, estimate))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mark_diverged(ranked, 10.0)
    ranked.sort(key=lambda entry: entry.estimate.initial_value, reverse=True)
    return [entry.name for entry in ranked if entry.reliable]


def metrics(rows: dict, estimator: str, guarded: bool = False) -> dict:
    """How ``estimator``'s values rank the candidates against the truth; ``guarded``: as ``select_policy`` does,
    the diverged fits left out (the correlations over the trusted candidates, the choice among them)."""
    names = trusted(rows, estimator) if guarded else list(rows)
    suffix = "_stochastic" if estimator in STOCHASTIC else ""  # what the estimator values: see the docstring
    truth = np.array([rows[n][f"true_discounted{suffix}"] for n in names])
    scores = np.array([rows[n][f"true_score{suffix}"] for n in names])
    values = np.array([rows[n][estimator] for n in names])
    constant = np.ptp(values) == 0
    chosen = int(np.argmax(values))
    best_score = max(row[f"true_score{suffix}"] for row in rows.values())  # over every candidate, trusted or not
    return {
        "spearman_discounted": float("nan") if constant else spearman(values, truth),
        "spearman_score": float("nan") if constant else spearman(values, scores),
        "regret": float("nan") if constant else float(best_score - scores[chosen]),
        "chosen": None if constant else names[chosen],
        "value_mae": float(np.mean(np.abs(values - truth))),
    }


#: bootstrap resamples of the candidates behind each interval
BOOTSTRAP = 2000


def bootstrap_intervals(rows: dict, estimator: str, guarded: bool = False) -> dict:
    """95% percentile intervals of :func:`metrics`' Spearman (discounted), regret@1 and value error over the
    candidates resampled with replacement (a resample whose values or truths are all equal counts no Spearman)."""
    rng = np.random.default_rng(0)
    names = list(rows)
    drawn: dict[str, list[float]] = {"spearman_discounted": [], "regret": [], "value_mae": []}
    for _ in range(BOOTSTRAP):
        picked = rng.choice(len(names), size=len(names), replace=True)
        sample = {f"{names[i]}#{k}": rows[names[i]] for k, i in enumerate(picked)}
        m = metrics(sample, estimator, guarded)
        for key, values in drawn.items():
            if np.isfinite(m[key]):
                values.append(m[key])
    return {
        key: tuple(np.percentile(values, [2.5, 97.5])) if values else (np.nan, np.nan) for key, values in drawn.items()
    }


def report(results: dict, args: argparse.Namespace, run: dict | None = None) -> None:
    """The report of ``results``; ``run``: the command, time and machine of the run that measured them, where this
    is a report written again from its records."""
    measured = []
    if run is not None:
        machine = run["machine"]
        measured = [
            f"Its figures were measured {run['when']} with `{run['command']}` ({machine['cpu']}, "
            f"{machine['cores']} cores); this report is written again from that run's records, with the intervals.",
            "",
        ]
    lines = [
        *measured,
        f"FQE: {args.fqe_steps} gradient steps per policy (nets 256x256, batch 256, the target network copied every "
        f"given number of steps, 10% of the episodes held out), gamma {args.gamma}; truth: {args.episodes} "
        "deterministic rollouts per "
        f"policy. Candidate models: nets 64x64, batch 256, seed 0. Model-based: {getattr(args, 'model_steps', 0)} "
        "gradient steps of the dynamics ensemble (seed 0), rollouts until gamma^t < 1e-3.",
        "",
    ]
    summary = {}
    for task, result in results.items():
        rows = result["rows"]
        for row in rows.values():  # the lower bound select_policy(method="model", objective="lower_bound") ranks by
            if "model-based std" in row:
                row["model-based, 90% lower bound"] = row["model-based"] - LOWER_BOUND_Z * row["model-based std"]
        fqe_names = [fqe_name(variant) for variant in args.fqe_variants]
        columns = [*fqe_names, *(e for e in ESTIMATORS if e in next(iter(rows.values())))]  # older runs: fewer
        lines += [f"## {task} (`{result['dataset']}`)", ""]
        shown = [c for c in columns if c not in STOCHASTIC]  # WIS and DR: in the stochastic policies' table
        lines += ["| policy | true score | true discounted return | " + " | ".join(shown) + " |"]
        lines += ["|---|---|---|" + "---|" * len(shown)]
        for name, row in sorted(rows.items(), key=lambda item: -item[1]["true_discounted"]):
            cells = [f"{row[c]:.2f}" for c in shown]
            lines.append(
                f"| {name} | {row['true_score']:.1f} | {row['true_discounted']:.2f} | " + " | ".join(cells) + " |"
            )
        scores = np.array([row["true_score"] for row in rows.values()])
        random_regret = float(np.mean(scores.max() - scores))
        if "true_score_stochastic" in next(iter(rows.values())):
            sampled = np.array([row["true_score_stochastic"] for row in rows.values()])
            lines += [
                "",
                "The stochastic policies (what WIS and DR value), their rolled-out truth and the effective sample "
                "sizes of their weights (of the data's episodes):",
                "",
                "| policy | true score | true discounted return | WIS | ESS | DR |",
                "|---|---|---|---|---|---|",
            ]
            for name, row in sorted(rows.items(), key=lambda item: -item[1]["true_discounted_stochastic"]):
                lines.append(f"| {name} | {row['true_score_stochastic']:.1f} | {row['true_discounted_stochastic']:.2f} "
                             f"| {row['WIS']:.2f} | {row['WIS ess']:.1f} | {row['DR']:.2f} |")  # fmt: skip
            random_stochastic = float(np.mean(sampled.max() - sampled))
        lines += [
            "",
            "Each figure with its 95% bootstrap interval over the policies:",
            "",
            "| estimator | Spearman (discounted) | Spearman (score) | regret@1 (score) | chosen | value MAE |",
        ]
        lines += ["|---|---|---|---|---|---|"]
        summary[task] = {}
        for estimator, guarded in [*((name, False) for name in columns), *((name, True) for name in fqe_names)]:
            m = metrics(rows, estimator, guarded)
            ci = bootstrap_intervals(rows, estimator, guarded)
            label = f"{estimator}, as select_policy chooses" if guarded else estimator
            summary[task][label] = {**m, "intervals": ci}
            chosen = m["chosen"] or "(no ranking: one value for all)"
            rho, regret, mae = (
                f"{m[key]:.{digits}f} [{ci[key][0]:.{digits}f}, {ci[key][1]:.{digits}f}]"
                for key, digits in (("spearman_discounted", 2), ("regret", 1), ("value_mae", 2))
            )
            lines.append(f"| {label} | {rho} | {m['spearman_score']:.2f} | {regret} | {chosen} | {mae} |")
        lines.append(f"| uniformly random choice | | | {random_regret:.1f} (expected) | | |")
        if "true_score_stochastic" in next(iter(rows.values())):
            lines.append(
                f"| uniformly random choice, stochastic policies | | | {random_stochastic:.1f} (expected) | | |"
            )
        seconds = np.mean([row[f"{fqe_names[0]} seconds"] for row in rows.values()])
        lines += ["", f"One FQE fit: {seconds:.0f} s; training the candidates: {result['train_seconds']:.0f} s."]
        if "model_seconds" in result:
            lines += [f"The dynamics ensemble (5 members of 200x200x200): fitted in {result['model_seconds']:.0f} s, "
                      f"held-out error {result['model_error']:.3g} (standardised; 1 is the mean's)."]  # fmt: skip
        lines += [""]
    write_results(
        "ope" + (f"_{args.tag}" if args.tag else ""),
        "\n".join(lines),
        {"results": results, "summary": summary, "args": vars(args), **({"run": run} if run else {})},
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
