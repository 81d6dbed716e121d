"""Real vs generated states in 2-D (the paper's Figs. 3-4)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th


def boundary_states(model: Any, n_states: int = 1000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(data_states, generated_states)`` for ``n_states`` origin states of a fitted BCQL model."""
    buffer = model.replay_buffer
    rng = th.Generator(device=model.device)
    rng.manual_seed(seed)
    rows = buffer.obs_index[th.randint(buffer.size(), (n_states,), generator=rng, device=model.device)]
    data = buffer.observations[rows]
    return data.cpu().numpy(), model.generator.sample(data).cpu().numpy()


def plot_boundary_states(model: Any, n_states: int = 1000, dims: tuple[int, int] | None = None, ax: Any = None):  # type: ignore[no-untyped-def]
    """Scatter data states and their boundary states in 2-D.

    :param dims: two observation dimensions to show; ``None`` projects on the data's first two
        principal components
    :return: the matplotlib axes
    """
    import matplotlib.pyplot as plt

    data, generated = boundary_states(model, n_states)
    if dims is None:
        mean = data.mean(0)
        _, _, vt = np.linalg.svd(data - mean, full_matrices=False)
        basis = vt[:2].T
        data_2d, gen_2d = (data - mean) @ basis, (generated - mean) @ basis
        labels = ("PC 1", "PC 2")
    else:
        data_2d, gen_2d = data[:, list(dims)], generated[:, list(dims)]
        labels = (f"obs[{dims[0]}]", f"obs[{dims[1]}]")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4))
    ax.scatter(data_2d[:, 0], data_2d[:, 1], s=4, alpha=0.5, label="data states")
    ax.scatter(gen_2d[:, 0], gen_2d[:, 1], s=4, alpha=0.5, label="generated boundary states")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.legend()
    return ax
