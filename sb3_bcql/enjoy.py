"""``python -m sb3_bcql.enjoy``: rl_zoo3's ``enjoy`` for ``cql`` and ``bcql`` models (all its flags).

The model is loaded without its dataset, so no replay buffer is allocated. The run's ``config.yml`` and
``args.yml`` are read with YAML's safe loader (plus the tags rl_zoo3 writes) and ``--env-kwargs`` is parsed
without ``eval``, and the classes its config names (``env_wrapper``, ``vec_env_wrapper``, ...) must come from
gymnasium, stable_baselines3, sb3_contrib, rl_zoo3 or sb3_bcql unless ``--trust-config`` is given
(:mod:`sb3_bcql.zoo.safe_config`); the model file itself holds pickled objects, so it must come from a trusted
source. Example::

    python -m sb3_bcql.enjoy --algo bcql --env Hopper-v5 -f logs --no-render -n 5000
"""

from __future__ import annotations

import sys

import gymnasium as gym

from sb3_bcql.common.data import DatasetError
from sb3_bcql.common.loading import ModelFileError
from sb3_bcql.zoo import register
from sb3_bcql.zoo.safe_config import UnsafeConfigError, harden_rl_zoo3


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    trust_config = "--trust-config" in argv
    argv = [argument for argument in argv if argument != "--trust-config"]
    register()
    harden_rl_zoo3(trust_config)
    import rl_zoo3.enjoy

    sys.argv = [sys.argv[0], *argv]
    try:
        rl_zoo3.enjoy.enjoy()
    except (UnsafeConfigError, ModelFileError, DatasetError, FileNotFoundError, gym.error.Error) as error:
        sys.exit(f"error: {error}")
    except AssertionError as error:  # rl_zoo3's checks of the log folder ("The logs/cql folder was not found")
        sys.exit(f"error: {error or 'rl_zoo3 refused the arguments'}")


if __name__ == "__main__":
    main()
