"""``python -m sb3_bcql.enjoy``: rl_zoo3's ``enjoy`` for ``cql`` and ``bcql`` models (all its flags).

The model is loaded without its dataset, so no replay buffer is allocated. The run's ``config.yml`` and
``args.yml`` are read with YAML's safe loader (plus the tags rl_zoo3 writes) and ``--env-kwargs`` is parsed
without ``eval`` (:mod:`sb3_bcql.zoo.safe_config`); the model file itself holds pickled objects, so it must
come from a trusted source. Example::

    python -m sb3_bcql.enjoy --algo bcql --env Hopper-v5 -f logs --no-render -n 5000
"""

from __future__ import annotations

import sys

from sb3_bcql.zoo import register
from sb3_bcql.zoo.safe_config import harden_rl_zoo3


def main(argv: list[str] | None = None) -> None:
    register()
    harden_rl_zoo3()
    import rl_zoo3.enjoy

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    rl_zoo3.enjoy.enjoy()


if __name__ == "__main__":
    main()
