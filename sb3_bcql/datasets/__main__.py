"""``python -m sb3_bcql.datasets build|minigrid|record|from-replay-buffer|combine|import-d4rl|list``."""

from __future__ import annotations

import argparse

import gymnasium as gym

from sb3_bcql.common.cli import refuse
from sb3_bcql.datasets.builder import LEVELS, build_datasets
from sb3_bcql.datasets.combine import combine_datasets
from sb3_bcql.datasets.d4rl_import import import_d4rl
from sb3_bcql.datasets.minigrid import MINIGRID_LEVELS, build_minigrid_datasets
from sb3_bcql.datasets.record import record_dataset
from sb3_bcql.datasets.replay_buffer import replay_buffer_to_dataset


def _ref(args: argparse.Namespace) -> tuple[float, float] | None:
    if (args.ref_min is None) != (args.ref_max is None):
        refuse("give both --ref-min and --ref-max, or neither")
    return None if args.ref_min is None else (args.ref_min, args.ref_max)


def _add_new_dataset_arguments(parser: argparse.ArgumentParser, example: str) -> None:
    """The new dataset's id, its reference returns and ``--overwrite``."""
    parser.add_argument("--id", required=True, help=f"new dataset id, e.g. {example}")
    parser.add_argument("--ref-min", type=float, default=None, help="random return of the normalised score")
    parser.add_argument("--ref-max", type=float, default=None, help="expert return of the normalised score")
    parser.add_argument("--overwrite", action="store_true", help="replace a dataset with the new id")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.datasets", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    build = sub.add_parser("build", help="build D4RL-style datasets for a Gymnasium env")
    build.add_argument("--env", required=True, help="Gymnasium env id, e.g. Hopper-v5")
    build.add_argument("--levels", nargs="+", default=["medium"], choices=LEVELS)
    build.add_argument("--steps", type=int, default=1_000_000, help="steps per dataset")
    build.add_argument(
        "--sac-steps",
        type=int,
        default=None,
        help="online SAC steps of the behaviour learner (default: 1,000,000 where a level needs one; an env "
        "without known reference returns needs --sac-steps, --ref-min/--ref-max or --behavior-policy)",
    )
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--namespace", default="local")
    build.add_argument("--version", type=int, default=0)
    build.add_argument("--behavior-policy", default=None, help="a saved SB3 agent to use as the expert")
    build.add_argument(
        "--ref-min",
        type=float,
        default=None,
        help="random return for the normalised score",
    )
    build.add_argument(
        "--ref-max",
        type=float,
        default=None,
        help="expert return for the normalised score",
    )
    build.add_argument(
        "--medium-score",
        type=float,
        default=None,
        help="the normalised score the medium checkpoint is chosen nearest (D4RL's medium level: 30-60); default: "
        "a third of the way to the trained expert's return",
    )
    build.add_argument("--overwrite", action="store_true", help="replace datasets that exist")
    build.add_argument(
        "--no-reuse-behavior",
        action="store_true",
        help="train the SAC behaviour learner afresh and keep nothing (default: keep it and reuse it)",
    )
    build.add_argument("--quiet", action="store_true", help="no progress bars")

    grid = sub.add_parser("minigrid", help="record MiniGrid datasets from the BabyAI bot (image observations)")
    grid.add_argument("--env", required=True, help="a MiniGrid task, e.g. BabyAI-GoToRedBallGrey-v0")
    grid.add_argument("--levels", nargs="+", default=["noisy-expert"], choices=MINIGRID_LEVELS)
    grid.add_argument("--steps", type=int, default=100_000, help="steps per dataset")
    grid.add_argument("--seed", type=int, default=0)
    grid.add_argument("--namespace", default="local")
    grid.add_argument("--version", type=int, default=0)
    grid.add_argument("--overwrite", action="store_true", help="replace datasets that exist")

    imp = sub.add_parser("import-d4rl", help="convert a D4RL-format hdf5 file into a Minari dataset")
    imp.add_argument("file")
    imp.add_argument("--env", required=True)
    imp.add_argument("--id", required=True, help="new dataset id, e.g. local/hopper/medium-v2")
    imp.add_argument("--ref-min", type=float, default=None)
    imp.add_argument("--ref-max", type=float, default=None)
    imp.add_argument("--overwrite", action="store_true")

    combine = sub.add_parser(
        "combine",
        help="one dataset of the episodes of several, e.g. D4RL's medium-expert from the public medium and expert",
    )
    combine.add_argument("datasets", nargs="+", help="two or more dataset ids or folders, of the same env")
    combine.add_argument("--id", required=True, help="new dataset id, e.g. local/hopper/medium-expert-v0")
    combine.add_argument("--ref-min", type=float, default=None, help="random return (default: the sources')")
    combine.add_argument("--ref-max", type=float, default=None, help="expert return (default: the sources')")
    combine.add_argument("--download", action="store_true", help="fetch missing sources from the Minari hub")
    combine.add_argument("--overwrite", action="store_true", help="replace a dataset with the new id")

    images = sub.add_parser(
        "image-only", help="a MiniGrid dataset of Dict observations (Minari's minigrid/*) as one of its images"
    )
    images.add_argument("source", help="the dataset, e.g. minigrid/BabyAI-GoToRedBall/optimal-v0")
    _add_new_dataset_arguments(images, "local/babyai-gotoredball/optimal-image-v0")  # refs default: the source's
    images.add_argument("--download", action="store_true", help="fetch the source from the Minari hub")

    record = sub.add_parser("record", help="record a saved SB3 agent (any algorithm) as a dataset")
    record.add_argument("agent", help="the saved agent's zip (SB3's or this package's; loading it runs its code)")
    record.add_argument("--env", required=True, help="Gymnasium env id")
    record.add_argument("--steps", type=int, required=True, help="transitions to record, over all envs")
    record.add_argument("--n-envs", type=int, default=1, help="envs stepped side by side (an SB3 DummyVecEnv)")
    record.add_argument("--deterministic", action="store_true", help="the agent's deterministic actions")
    record.add_argument("--noise", type=float, default=None, help="std of Gaussian noise on actions scaled to [-1, 1]")
    record.add_argument("--epsilon", type=float, default=0.0, help="probability of a uniform random action")
    record.add_argument("--seed", type=int, default=None)
    _add_new_dataset_arguments(record, "local/hopper/sac-expert-v0")
    record.add_argument("--quiet", action="store_true", help="no progress bar")

    replay = sub.add_parser("from-replay-buffer", help="convert an SB3 replay buffer (replay_buffer.pkl) to a dataset")
    replay.add_argument("buffer", help="the pickle model.save_replay_buffer or rl_zoo3's --save-replay-buffer wrote")
    replay.add_argument("--env", required=True, help="the Gymnasium env id the buffer was collected on")
    replay.add_argument("--steps", type=int, default=None, help="keep each env's first STEPS transitions only")
    replay.add_argument(
        "--actions-unscaled", action="store_true", help="the buffer's actions are in the env's units, not [-1, 1]"
    )
    replay.add_argument(
        "--dones-are", choices=["terminated", "truncated"], default=None,
        help="what the dones of a buffer without timeouts (handle_timeout_termination=False) were",
    )  # fmt: skip
    replay.add_argument(
        "--wrapped", choices=["error", "drop-first"], default="error",
        help="a full buffer: refuse it, or drop its oldest part episode",
    )  # fmt: skip
    _add_new_dataset_arguments(replay, "local/hopper/sac-replay-v0")

    sub.add_parser("list", help="list the local Minari datasets")

    args = parser.parse_args(argv)
    try:
        run(args)
    except (ValueError, FileExistsError, FileNotFoundError, gym.error.Error) as error:  # bad input: no traceback
        refuse(f"{error}")


def run(args: argparse.Namespace) -> None:
    """Run the parsed command."""
    if args.command == "build":
        built = build_datasets(
            args.env,
            levels=args.levels,
            n_steps=args.steps,
            sac_timesteps=args.sac_steps,
            seed=args.seed,
            namespace=args.namespace,
            version=args.version,
            behavior_policy=args.behavior_policy,
            ref_scores=_ref(args),
            overwrite=args.overwrite,
            reuse_behavior=not args.no_reuse_behavior,
            progress=not args.quiet,
            medium_score=args.medium_score,
        )
        for dataset in built.values():
            meta = dataset.storage.metadata
            print(
                f"built {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps, "
                f"ref scores {meta['ref_min_score']:.1f} / {meta['ref_max_score']:.1f}"
            )
    elif args.command == "minigrid":
        built = build_minigrid_datasets(
            args.env, levels=args.levels, n_steps=args.steps, seed=args.seed, namespace=args.namespace,
            version=args.version, overwrite=args.overwrite,
        )  # fmt: skip
        for dataset in built.values():
            meta = dataset.storage.metadata
            print(
                f"built {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps, "
                f"ref scores {meta['ref_min_score']:.3f} / {meta['ref_max_score']:.3f}"
            )
    elif args.command == "image-only":
        from sb3_bcql.datasets.image_only import image_only_dataset

        dataset = image_only_dataset(
            args.source, args.id, ref_scores=_ref(args), download=args.download, overwrite=args.overwrite
        )
        print(
            f"wrote {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps, env "
            f"{dataset.env_spec.id if dataset.env_spec else None}"
        )
    elif args.command == "record":
        from stable_baselines3.common.env_util import make_vec_env

        from sb3_bcql.datasets.builder import load_agent

        _ref(args)  # both or neither, before the agent is loaded
        agent = load_agent(args.agent)
        venv = make_vec_env(args.env, n_envs=args.n_envs)
        dataset = record_dataset(
            agent, venv, args.steps, args.id, deterministic=args.deterministic, action_noise=args.noise,
            epsilon=args.epsilon, seed=args.seed, ref_scores=_ref(args), overwrite=args.overwrite,
            progress=not args.quiet,
        )  # fmt: skip
        print(f"recorded {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps")
    elif args.command == "from-replay-buffer":
        dataset = replay_buffer_to_dataset(
            args.buffer, args.id, args.env, n_steps=args.steps, actions_scaled=not args.actions_unscaled,
            dones_are=args.dones_are, wrapped=args.wrapped, ref_scores=_ref(args), overwrite=args.overwrite,
        )  # fmt: skip
        print(
            f"converted {args.buffer} into {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps"
        )
    elif args.command == "combine":
        dataset = combine_datasets(
            args.datasets, args.id, ref_scores=_ref(args), download=args.download, overwrite=args.overwrite
        )
        print(
            f"combined {', '.join(args.datasets)} into {dataset.id}: {dataset.total_episodes} episodes, "
            f"{dataset.total_steps} steps"
        )
    elif args.command == "import-d4rl":
        dataset = import_d4rl(
            args.file,
            args.env,
            args.id,
            ref_scores=_ref(args),
            overwrite=args.overwrite,
        )
        print(f"imported {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps")
    else:
        import minari

        for dataset_id, meta in minari.list_local_datasets().items():
            print(f"{dataset_id}\t{meta.get('total_steps')} steps\t{meta.get('total_episodes')} episodes")


if __name__ == "__main__":
    main()
