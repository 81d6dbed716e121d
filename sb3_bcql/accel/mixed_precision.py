"""``use_bf16``: every forward under bf16 autocast; the losses and optimiser states stay fp32."""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_bcql.accel.options import SpeedOptions


def validate(options: SpeedOptions) -> None:
    """Refuse a ``use_bf16`` that is not a flag."""
    if not isinstance(options.use_bf16, bool):
        raise ValueError(f"`use_bf16` must be True or False, got {options.use_bf16!r}.")


def apply(evaluator: Any, options: SpeedOptions) -> None:
    """Run the evaluator's forwards under bf16 autocast."""
    if options.use_bf16:
        evaluator.autocast_dtype = th.bfloat16
