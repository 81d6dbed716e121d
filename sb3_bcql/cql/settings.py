"""The ranges of CQL's settings that take a check of their own (the others are declared with
:mod:`sb3_bcql.common.settings`' common ones in its signature)."""

from __future__ import annotations

import math
from typing import Annotated, Any

from sb3_bcql.common.settings import Number
from sb3_bcql.common.validation import check_number

#: a number, or an infinity where it means "no clip"
Unbounded = Annotated[float, Number(allow_infinite=True)]


def check_entropy_coefficient(name: str, ent_coef: Any) -> None:
    """Refuse an ``ent_coef`` that is neither a finite number >= 0, ``"auto"`` nor ``"auto_<initial value > 0>"``."""
    if isinstance(ent_coef, str):
        kind, _, initial = ent_coef.partition("_")
        if kind != "auto":
            raise ValueError(f"`ent_coef` must be a number >= 0, 'auto' or 'auto_<initial value>', got {ent_coef!r}.")
        if initial:
            try:
                value = float(initial)
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"`ent_coef={ent_coef!r}`: the initial value after 'auto_' must be a number > 0.")
        return
    check_number(name, ent_coef, low=0.0)


def check_target_entropy(name: str, value: Any) -> None:
    """Refuse a ``target_entropy`` that is neither ``"auto"`` nor a finite number."""
    if value != "auto":
        check_number(name, value)


def check_clip_order(clip_min: float, clip_max: float) -> None:
    """Refuse clips of the conservative gap that leave no interval between them."""
    if not clip_min < clip_max:
        raise ValueError(
            f"cql_clip_diff_min ({clip_min}) must be below cql_clip_diff_max ({clip_max}): "
            "the gap would be clipped to a constant and the conservative term would have no gradient."
        )
