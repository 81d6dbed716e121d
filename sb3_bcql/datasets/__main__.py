"""``python -m sb3_bcql.datasets build|combine|import-d4rl|list``."""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym

from sb3_bcql.datasets.builder import LEVELS, build_datasets
from sb3_bcql.datasets.combine import combine_datasets
from sb3_bcql.datasets.d4rl_import import import_d4rl


def _ref(args: argparse.Namespace) -> tuple[float, float] | None:
    if (args.ref_min is None) != (args.ref_max is None):
        sys.exit("error: give both --ref-min and --ref-max, or neither")
    return None if args.ref_min is None else (args.ref_min, args.ref_max)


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

    sub.add_parser("list", help="list the local Minari datasets")

    args = parser.parse_args(argv)
    try:
        run(args)
    except (ValueError, FileExistsError, FileNotFoundError, gym.error.Error) as error:  # bad input: no traceback
        sys.exit(f"error: {error}")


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
