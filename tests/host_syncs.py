"""Catch, on CPU, the tensor calls that make the host wait for the device on a GPU."""

from __future__ import annotations

import traceback

import torch as th
from torch.overrides import TorchFunctionMode

#: calls that read a value (or a data-dependent shape) back to the host
READ_BACKS = {
    th.Tensor.item,
    th.Tensor.tolist,
    th.Tensor.cpu,
    th.Tensor.numpy,
    th.Tensor.__bool__,
    th.Tensor.__float__,
    th.Tensor.__int__,
    th.Tensor.__index__,
    th.Tensor.nonzero,
    th.nonzero,
    th.Tensor.masked_select,
    th.masked_select,
    th.Tensor.unique,
    th.unique,
}


def _bool_mask_index(func, args) -> bool:  # type: ignore[no-untyped-def]
    if func is not th.Tensor.__getitem__ or len(args) < 2:
        return False
    index = args[1] if isinstance(args[1], tuple) else (args[1],)
    return any(isinstance(i, th.Tensor) and i.dtype == th.bool for i in index)


class HostSyncs(TorchFunctionMode):
    """While active, records where each read-back (``.item()``, ``bool(t)``, ``t[mask]``, ...) happens.
    On CPU they cost nothing, so only counting them shows what a GPU run would wait for."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        if func in READ_BACKS or _bool_mask_index(func, args):
            caller = traceback.extract_stack(limit=3)[1]
            self.calls.append(f"{getattr(func, '__name__', func)} at {caller.filename}:{caller.lineno}")
        return func(*args, **(kwargs or {}))
