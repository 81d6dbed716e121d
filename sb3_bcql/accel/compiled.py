"""``compile`` and ``compile_mode``: the actor's and the critics' forwards through ``torch.compile``."""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_bcql.accel.options import SpeedOptions

#: ``compile=True`` raises ``torch._dynamo.config.recompile_limit`` to at least this
MIN_RECOMPILE_LIMIT = 64
#: the values ``compile_mode`` takes (``torch.compile``'s ``mode``)
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
#: the compile modes that record CUDA graphs on a GPU
CUDA_GRAPH_COMPILE_MODES = ("reduce-overhead", "max-autotune")


def validate(options: SpeedOptions) -> None:
    """Refuse an unknown ``compile_mode``, or one given without ``compile=True``."""
    if not isinstance(options.compile, bool):
        raise ValueError(f"`compile` must be True or False, got {options.compile!r}.")
    mode = options.compile_mode
    if mode is not None and mode not in COMPILE_MODES:
        raise ValueError(f"`compile_mode` must be None or one of {COMPILE_MODES}, got {mode!r}.")
    if mode is not None and not options.compile:
        raise ValueError(f"`compile_mode={mode!r}` needs `compile=True`: pass both, or neither.")


def apply(evaluator: Any, options: SpeedOptions) -> None:
    """Compile the evaluator's three forwards; with a CUDA-graph mode on a GPU, mark each step's start."""
    if not options.compile:
        return
    # Every (architecture, grad mode, autocast dtype) of a model is one more compiled variant of SB3's
    # critic forward, the same function for all models. After `recompile_limit` variants of one function
    # in a process PyTorch runs it eagerly for good, so a third model would silently lose compile.
    th._dynamo.config.recompile_limit = max(th._dynamo.config.recompile_limit, MIN_RECOMPILE_LIMIT)
    mode = options.compile_mode
    evaluator.critic_forward = th.compile(evaluator.critic_forward, mode=mode)
    evaluator.target_forward = th.compile(evaluator.target_forward, mode=mode)
    evaluator.actor_forward = th.compile(evaluator.actor_forward, mode=mode)
    if mode in CUDA_GRAPH_COMPILE_MODES and evaluator.device_type == "cuda":
        # the previous step's graph outputs are dead: their memory may be reused
        evaluator.step_hooks.append(th.compiler.cudagraph_mark_step_begin)
