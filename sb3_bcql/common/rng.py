"""The global random streams: a block run without moving them."""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator

import numpy as np
import torch as th


@contextlib.contextmanager
def preserved_rng() -> Iterator[None]:
    """Run a block without moving torch's (CPU and CUDA), NumPy's or Python's global RNG streams: work done on
    the side (a generator's setup, an FQE fitted inside a training run) leaves the run's draws as they were."""
    np_state, py_state = np.random.get_state(), random.getstate()
    devices = list(range(th.cuda.device_count())) if th.cuda.is_available() else []
    with th.random.fork_rng(devices=devices):
        yield
    np.random.set_state(np_state)
    random.setstate(py_state)
