"""The device-side guard of the finite checks: non-finite updates skipped without a host sync.

A finite check of the losses is a host sync, free on a CPU and a wait for the device on a GPU. Between
two checks the guard keeps training safe without one: PyTorch's fused Adam leaves the parameters and the
optimiser state untouched when its ``found_inf`` tensor is 1 (the flag AMP's ``GradScaler`` sets). Here
it is one flag for all the guarded optimisers, raised for good at the first non-finite loss, so NaN never
reaches the weights, and the next host check reads the flag and reports the step.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch as th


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
            optimizer.found_inf = self.skip  # type: ignore[attr-defined]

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
