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

from sb3_bcql.common.cli import refuse
from sb3_bcql.common.data import DatasetError
from sb3_bcql.common.loading import ModelFileError
from sb3_bcql.zoo import register
from sb3_bcql.zoo.safe_config import SafeStoreDict, UnsafeConfigError, harden_rl_zoo3


def check_env_kwargs(argv: list[str]) -> None:
    """Make the env once with ``--env-kwargs``, before rl_zoo3 loads anything: an argument the env does not take
    is an error line (exit status 2), not a traceback from deep inside the evaluation loop."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.enjoy", add_help=False)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--env-kwargs", nargs="+", action=SafeStoreDict, default={})
    known, _ = parser.parse_known_args(argv)
    if not known.env_kwargs:
        return
    try:
        gym.make(known.env, **known.env_kwargs).close()
    except gym.error.Error:
        return  # an env id rl_zoo3 registers later (--gym-packages) or not at all: rl_zoo3 says which
    except Exception as error:  # the env's own refusal of its arguments, whatever its type
        parser.error(
            f"--env-kwargs: {known.env} cannot be made with {known.env_kwargs} ({type(error).__name__}: {error})"
        )


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    trust_config = "--trust-config" in argv
    argv = [argument for argument in argv if argument != "--trust-config"]
    register()
    harden_rl_zoo3(trust_config)
    check_env_kwargs(argv)
    import rl_zoo3.enjoy

    sys.argv = [sys.argv[0], *argv]
    try:
        rl_zoo3.enjoy.enjoy()
    except (UnsafeConfigError, ModelFileError, DatasetError, FileNotFoundError, gym.error.Error) as error:
        refuse(f"{error}")
    except AssertionError as error:  # rl_zoo3's checks of the log folder ("The logs/cql folder was not found")
        refuse(f"{error or 'rl_zoo3 refused the arguments'}")


if __name__ == "__main__":
    main()
