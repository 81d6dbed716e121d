"""The speed options of a model: how its networks are run, never what they compute."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class SpeedOptions:
    """How CQL's networks are run. Each option changes the results by float rounding at most.

    :func:`~sb3_bcql.accel.make_speed_options` builds it and checks it (each speed mode checks the
    options it reads); the algorithms take the same fields as keyword arguments.

    :param use_bf16: run the network forwards under bf16 autocast (fast on CPUs with AMX and on
        GPUs). Losses and optimiser states stay fp32; on CPU the blocked critic computes in bf16 too
    :param compile: ``torch.compile`` the actor's and the critics' forwards (the first steps compile).
        Raises ``torch._dynamo.config.recompile_limit`` to at least
        :data:`~sb3_bcql.accel.compiled.MIN_RECOMPILE_LIMIT`: every model adds compiled variants of the
        same SB3 forwards, and past PyTorch's limit (8) they would silently run eagerly
    :param compile_mode: ``torch.compile``'s ``mode`` with ``compile=True`` (``None``: PyTorch's default).
        ``"reduce-overhead"`` and ``"max-autotune"`` record the compiled forwards and their backwards as
        CUDA graphs on a GPU, replayed each step without per-kernel launches (each gradient step then
        starts with ``torch.compiler.cudagraph_mark_step_begin()``); on CPU they compile as the default does
    :param critic_block_rows: evaluate the critics on the data and sampled actions (the bulk of a CQL
        step) in blocks of about this many rows, with a hand-written backward
        (:mod:`sb3_bcql.accel.blocked_critic`). ``None`` (default): on CPU, blocks whose activations fit a
        core's cache (:func:`~sb3_bcql.accel.blocked_critic.default_block_rows`); SB3's forward and autograd
        on other devices. ``0``: always SB3's forward. Critics other than Linear + ReLU MLPs always take
        SB3's forward
    """

    use_bf16: bool = False
    compile: bool = False
    compile_mode: str | None = None
    critic_block_rows: int | None = None

    def as_kwargs(self) -> dict[str, object]:
        """The options as the keyword arguments a model takes."""
        return dataclasses.asdict(self)
