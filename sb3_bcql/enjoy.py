"""``python -m sb3_bcql.enjoy``: rl_zoo3's ``enjoy`` for ``cql`` and ``bcql`` models (all its flags).

The model is loaded without its dataset, so no replay buffer is allocated. Example::

    python -m sb3_bcql.enjoy --algo bcql --env Hopper-v5 -f logs --no-render -n 5000
"""

from __future__ import annotations

import sys

from sb3_bcql.zoo import register


def main(argv: list[str] | None = None) -> None:
    register()
    import rl_zoo3.enjoy

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    rl_zoo3.enjoy.enjoy()


if __name__ == "__main__":
    main()
