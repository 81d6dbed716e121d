"""``python -m sb3_bcql.train``: rl_zoo3's ``train`` with ``cql`` and ``bcql``, trained offline.

Every rl_zoo3 flag works as in rl_zoo3 (``--algo``, ``--env``, ``-conf``, ``-n``, ``--eval-freq``,
``--save-freq``, ``-P``, ``-tb``, ``--seed``, ``-params``, ``-i``, ``-optimize``, ``--storage`` ...), plus:

  --dataset TASK_OR_ID   the entry ``<env>@<task>`` of the hyperparameter file (e.g. ``medium-replay``),
                         or a dataset id (the env's entry made for it, else its default entry with it)
  --trust-config         accept any importable class in the keys that name classes (policy, callback,
                         env_wrapper, vec_env_wrapper, replay_buffer_class); without it, only classes of
                         gymnasium, stable_baselines3, sb3_contrib, rl_zoo3 and sb3_bcql are. Importing a
                         module can run any code: use it only for configs you wrote

Without ``-conf``, the hyperparameters are read from ``zoo_hyperparams/<algo>.yml``.

Example::

    python -m sb3_bcql.train --algo bcql --env Hopper-v5 --dataset medium-replay -P --eval-freq 10000
"""

from __future__ import annotations

import argparse
import sys

from sb3_bcql.common.data import DatasetError
from sb3_bcql.zoo import ZooConfigError, register
from sb3_bcql.zoo.safe_config import UnsafeConfigError, harden_rl_zoo3


def _split_argv(argv: list[str]) -> tuple[str | None, bool, list[str]]:
    """Take ``--dataset`` and ``--trust-config`` out of the command line; the rest is rl_zoo3's."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--dataset", default=None)
    parser.add_argument("--trust-config", action="store_true")
    known, rest = parser.parse_known_args(argv)
    return known.dataset, known.trust_config, rest


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        print(__doc__)
    dataset, trust_config, rest = _split_argv(argv)
    register()
    harden_rl_zoo3(trust_config)  # -params parsed, and YAML read, without running code
    import rl_zoo3.train

    from sb3_bcql.zoo.experiment import OfflineExperimentManager

    managers = []

    def manager(*args, **kwargs):
        managers.append(OfflineExperimentManager(*args, dataset=dataset, trust_config=trust_config, **kwargs))
        return managers[-1]

    # rl_zoo3's train() builds its ExperimentManager by name: give it the offline one
    rl_zoo3.train.ExperimentManager = manager  # type: ignore[misc,assignment]  # a factory in the class's place
    sys.argv = [sys.argv[0], *rest]
    try:
        rl_zoo3.train.train()
    except (DatasetError, ZooConfigError, UnsafeConfigError) as error:
        sys.exit(f"error: {error}")
    except ValueError as error:
        if managers:  # raised while training: a traceback is what tells where
            raise
        sys.exit(f"error: {error}")  # rl_zoo3's checks of the command line (an env id not registered, ...)


if __name__ == "__main__":
    main()
