"""The finite checks of the losses: training stops before a NaN or an inf reaches the weights.

:class:`FiniteChecks` is the one object the algorithms ask: every ``every`` gradient steps it checks the losses on
the host (a sync: free on a CPU, a wait for the device on a GPU) and raises :class:`NonFiniteLossError` before the
optimiser steps. Between two checks, when every optimiser is fused Adam, its :class:`NonFiniteGuard` keeps
training safe without a sync: PyTorch's fused Adam leaves the parameters and the optimiser state untouched when
its ``found_inf`` tensor is 1 (the flag AMP's ``GradScaler`` sets). Here it is one flag for all the guarded
optimisers, raised for good at the first non-finite loss, and the next host check reads it and names the step.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch as th

#: ``finite_check_freq=None``'s period off the CPU, where a check waits for the device: the default log interval
DEVICE_CHECK_FREQ = 1000


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; training stopped before the weights were updated with it."""


class FiniteChecks:
    """The finite checks of one model's losses (see ``finite_check_freq`` of
    :class:`~sb3_bcql.common.offline.OfflineAlgorithm`).

    :param freq: check every ``freq`` gradient steps (``0``: never; ``None``: every step on CPU, every
        :data:`DEVICE_CHECK_FREQ` elsewhere when the optimisers can be guarded, else every step)
    :param owner: the model's name, for the messages
    """

    def __init__(self, freq: int | None, owner: str = "model"):
        #: the period of the host checks (``freq`` resolved by :meth:`setup`)
        self.every: int = 1 if freq is None else freq
        self.freq = freq
        self.owner = owner
        #: the device-side guard between checks (``None``: unguarded)
        self.guard: NonFiniteGuard | None = None

    def setup(self, optimizers: Iterable[th.optim.Optimizer | None], device: th.device) -> None:
        """Resolve the period for the device and ``optimizers`` (the ones that step the checked losses), and
        guard them on the device between checks when they are all fused Adam."""
        present = [optimizer for optimizer in optimizers if optimizer is not None]
        fused = guardable(present)
        if self.freq is None:
            self.every = DEVICE_CHECK_FREQ if fused and device.type != "cpu" else 1
        if self.every != 0 and fused:
            self.guard = NonFiniteGuard(present, device)

    def check(self, losses: dict[str, th.Tensor], n_updates: int, num_timesteps: int) -> None:
        """Before the optimiser steps of ``losses`` (gradient step ``n_updates + 1``): raise
        :class:`NonFiniteLossError` naming the step and the loss if one is not finite (on a checked step, a
        host sync); in between, with a guard, record it on the device, which skips the updates (no sync)."""
        if self.every == 0:
            return
        check_now = n_updates % self.every == 0
        if not check_now and self.guard is None:
            return
        values = th.stack([loss.detach().float().reshape(()) for loss in losses.values()])
        if not check_now:
            assert self.guard is not None
            self.guard.record(losses, values, n_updates + 1)
            return
        self.raise_if_skipped(n_updates)
        if not bool(th.isfinite(values).all()):
            bad = [name for name, v in zip(losses, values.tolist()) if not np.isfinite(v)]
            raise NonFiniteLossError(
                f"{self.owner}: non-finite {', '.join(bad)} at gradient step {n_updates + 1} "
                f"(timestep {num_timesteps + 1}); training stopped before the weights were updated. "
                "Lower the learning rates, normalise observations, or scale the rewards."
            )

    def raise_if_skipped(self, n_updates: int) -> None:
        """Raise :class:`NonFiniteLossError` if the guard has skipped updates (a host sync, only when it
        guarded steps since the last check)."""
        skipped = None if self.guard is None else self.guard.first_skipped()
        if skipped is None:
            return
        step, bad = skipped
        raise NonFiniteLossError(
            f"{self.owner}: non-finite {', '.join(bad)} at gradient step {step}; the updates from that "
            f"step on (to step {n_updates}) were skipped, so the networks hold the weights of step "
            f"{step - 1} (the target networks kept averaging toward them). Lower the learning rates, "
            "normalise observations, or scale the rewards."
        )


def guardable(optimizers: Iterable[th.optim.Optimizer]) -> bool:
    """Whether every optimiser is fused Adam, whose update the guard's ``found_inf`` flag can skip."""
    return all(isinstance(o, th.optim.Adam) and o.defaults.get("fused") for o in optimizers)


class NonFiniteGuard:
    """The device-side record of the first non-finite loss between host checks.

    :param optimizers: fused Adam optimisers (:func:`guardable`); their updates are skipped from the
        first non-finite loss on
    :param device: the device of the optimisers' parameters
    """

    def __init__(self, optimizers: Iterable[th.optim.Optimizer], device: th.device):
        #: ``found_inf`` of the guarded optimisers: 1.0 from the first non-finite loss on
        self.skip = th.zeros((), device=device)
        #: the gradient step of that loss (-1: none yet)
        self.step = th.full((), -1, dtype=th.long, device=device)
        #: per loss name, whether it was non-finite at that step
        self.losses: dict[str, th.Tensor] = {}
        #: host side: steps were guarded since the last read (only then is reading ``skip`` worth a sync)
        self.recorded = False
        for optimizer in optimizers:
            optimizer.found_inf = self.skip  # type: ignore[attr-defined]  # read by the guarded step

    def record(self, names: Iterable[str], values: th.Tensor, step: int) -> None:
        """Record on the device whether the losses ``values`` (named ``names``) of gradient ``step``
        are finite; from the first that is not, the guarded updates are skipped. No host sync."""
        bad = ~th.isfinite(values)
        first = (self.skip == 0) & bad.any()
        for name, is_bad in zip(names, bad, strict=True):
            flag = self.losses.setdefault(name, th.zeros((), dtype=th.bool, device=values.device))
            flag.logical_or_(first & is_bad)
        self.step.copy_(th.where(first, step, self.step))
        self.skip.copy_(th.maximum(self.skip, first.float()))
        self.recorded = True

    def first_skipped(self) -> tuple[int, list[str]] | None:
        """The step and the names of the first non-finite losses since updates were skipped, or ``None``
        (a host sync, only when steps were recorded since the last call)."""
        if not self.recorded:
            return None
        self.recorded = False
        if not bool(self.skip):
            return None
        return int(self.step), [name for name, flag in self.losses.items() if bool(flag)]
