"""``python -m sb3_bcql.train``: rl_zoo3's ``train`` with ``cql`` and ``bcql``, trained offline.

Every rl_zoo3 flag works as in rl_zoo3 (``--algo``, ``--env``, ``-conf``, ``-n``, ``--eval-freq``,
``--save-freq``, ``-P``, ``-tb``, ``--seed``, ``-params``, ``-i``, ``-optimize``, ``--storage`` ...), plus:

  --dataset TASK_OR_ID   the entry ``<env>@<task>`` of the hyperparameter file (e.g. ``medium-replay``),
                         or a dataset id (the env's entry made for it, else its default entry with it)
  --trust-config         accept any importable class in the keys that name classes (policy, callback,
                         env_wrapper, vec_env_wrapper, replay_buffer_class); without it, only classes of
                         gymnasium, stable_baselines3, sb3_contrib, rl_zoo3 and sb3_bcql are. Importing a
                         module can run any code: use it only for configs you wrote
  --objective {score,ope}
                         what -optimize maximises: ``score`` (default), the normalised score of
                         evaluation episodes in the env; ``ope``, the value fitted Q evaluation estimates
                         from the dataset alone (no env is stepped: for tasks without a simulator)
  --ope-steps N          FQE gradient steps per evaluation with ``--objective ope`` (default 5000)
  --ray-workers N        with -optimize: run the trials on N Ray tasks sharing the study (see
                         :mod:`sb3_bcql.zoo.ray_search`); ``--ray-address HOST:PORT`` (default: a local
                         instance bound to the loopback address), ``--ray-cpus-per-worker C`` (default 1),
                         ``--ray-gpus-per-worker G`` (default 0)

Without ``-conf``, the hyperparameters are read from ``zoo_hyperparams/<algo>.yml``.

Example::

    python -m sb3_bcql.train --algo bcql --env Hopper-v5 --dataset medium-replay -P --eval-freq 10000
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sb3_bcql.common.cli import refuse
from sb3_bcql.common.data import DatasetError
from sb3_bcql.common.finite_checks import NonFiniteLossError
from sb3_bcql.common.ray_cluster import RayClusterError
from sb3_bcql.zoo import OBJECTIVES, ZooConfigError, register
from sb3_bcql.zoo.ray_search import run_search_on_ray, split_ray_flags
from sb3_bcql.zoo.safe_config import UnsafeConfigError, harden_rl_zoo3


def _split_argv(argv: list[str]) -> tuple[dict[str, Any], list[str]]:
    """Take this package's flags out of the command line (as the manager's keyword arguments); the rest is
    rl_zoo3's."""
    parser = argparse.ArgumentParser(prog="sb3-bcql-train", add_help=False)
    parser.add_argument("--dataset", default=None)
    parser.add_argument("--trust-config", action="store_true")
    parser.add_argument("--objective", choices=OBJECTIVES, default="score")
    parser.add_argument("--ope-steps", type=int, default=5000)
    known, rest = parser.parse_known_args(argv)
    if known.ope_steps < 1:
        parser.error(f"--ope-steps must be a positive number of FQE gradient steps, not {known.ope_steps}")
    return vars(known), rest


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        print(__doc__)
    ray_flags, argv = split_ray_flags(argv)
    options, rest = _split_argv(argv)
    if ray_flags is not None:
        try:
            run_search_on_ray(argv, ray_flags)
        except RayClusterError as error:
            refuse(f"{error}")
        return
    register()
    harden_rl_zoo3(options["trust_config"])  # -params parsed, and YAML read, without running code
    import rl_zoo3.train

    from sb3_bcql.zoo.experiment import OfflineExperimentManager

    managers = []

    def manager(*args, **kwargs):
        managers.append(OfflineExperimentManager(*args, **options, **kwargs))
        return managers[-1]

    # rl_zoo3's train() builds its ExperimentManager by name: give it the offline one
    rl_zoo3.train.ExperimentManager = manager  # type: ignore[misc,assignment]  # a factory in the class's place
    sys.argv = [sys.argv[0], *rest]
    try:
        rl_zoo3.train.train()
    except (DatasetError, ZooConfigError, UnsafeConfigError) as error:
        refuse(f"{error}")
    except NonFiniteLossError as error:  # a run that diverged: its folder holds what it logged until then
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    except ValueError as error:
        if managers:  # raised while training: a traceback is what tells where
            raise
        refuse(f"{error}")  # rl_zoo3's checks of the command line (an env id not registered, ...)


if __name__ == "__main__":
    main()
