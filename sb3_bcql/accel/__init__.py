"""How the networks of CQL (and BCQL) are run: precision, compilation, the blocked critic. Plug-ins only.

CQL's update runs its networks through one :class:`~sb3_bcql.cql.forwards.NetworkForwards` (SB3's forwards
under autograd). :func:`make_speed_options` checks a model's speed options (its keyword arguments ``use_bf16``,
``compile``, ``compile_mode``, ``critic_block_rows``), and :func:`apply_speed_options` applies each module of
:data:`SPEED_MODES` to the forwards in turn; each reads the options only, never another mode's effect. None of
them changes the results beyond float rounding. Removing one is deleting its module, its line in
:data:`SPEED_MODES` and its field of :class:`SpeedOptions`; removing this package is deleting the four keyword
arguments of CQL and its one call of :func:`apply_speed_options`.
"""

from __future__ import annotations

from typing import Any

from sb3_bcql.accel import blocked_critic, compiled, mixed_precision
from sb3_bcql.accel.options import SpeedOptions

#: the speed modes, applied in this order over SB3's forwards: each module has ``validate(options)``
#: and ``apply(forwards, options)``
SPEED_MODES = (mixed_precision, compiled, blocked_critic)


def make_speed_options(**kwargs: Any) -> SpeedOptions:
    """:class:`SpeedOptions` of ``kwargs``, refused with a clear error where a speed mode cannot take them."""
    options = SpeedOptions(**kwargs)
    for mode in SPEED_MODES:
        mode.validate(options)
    return options


def apply_speed_options(forwards: Any, options: SpeedOptions) -> Any:
    """Apply ``options`` to ``forwards`` (a :class:`~sb3_bcql.cql.forwards.NetworkForwards`), and return it."""
    for mode in SPEED_MODES:
        mode.apply(forwards, options)
    return forwards


__all__ = ["SPEED_MODES", "SpeedOptions", "apply_speed_options", "make_speed_options"]
