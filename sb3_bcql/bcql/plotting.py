"""Real vs generated states in 2-D (the paper's Figs. 3-4)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th


def _sample_states(model: Any, n_states: int, seed: int) -> tuple[th.Tensor, th.Tensor]:
    """Data states and their boundary states, as the policy sees them (normalised if the model normalises)."""
    buffer = model.replay_buffer
    rng = th.Generator(device=model.device)
    rng.manual_seed(seed)
    rows = buffer.obs_index[th.randint(buffer.size(), (n_states,), generator=rng, device=model.device)]
    data = buffer.observations[rows]
    with th.no_grad():
        return data, model.generator.sample(data)


def boundary_states(
    model: Any, n_states: int = 1000, seed: int = 0, raw: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """``(data_states, generated_states)`` for ``n_states`` origin states of a fitted BCQL or BIQL model.

    :param raw: in the env's observation units (``True``), or as the policy sees them, normalised if the model
        normalises observations (``False``)
    """
    data, generated = _sample_states(model, n_states, seed)
    if raw:
        normalizer = model.policy.obs_normalizer
        data, generated = (states * normalizer.std + normalizer.mean for states in (data, generated))
    return data.cpu().numpy(), generated.cpu().numpy()


def boundary_entropies(model: Any, n_states: int = 1000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The reference policy's entropy at each of ``n_states`` data states and at their boundary states (Fig. 5).

    :return: ``(entropy_on_data, entropy_on_generated)``, one value per state (the exact entropy of the distribution
        the model's actors sample: the squashed Gaussian's by quadrature for BCQL, the Gaussian's for BIQL)
    """
    data, generated = _sample_states(model, n_states, seed)
    with th.no_grad():
        entropies = []
        for states in (data, generated):
            mean, log_std = model._reference_distribution(states)
            entropies.append(model._entropy(mean, log_std).cpu().numpy())
    return entropies[0], entropies[1]


def plot_boundary_states(
    model: Any, n_states: int = 1000, dims: tuple[int, int] | None = None, ax: Any = None, raw: bool = False
):
    """Scatter data states and their boundary states in 2-D.

    :param dims: two observation dimensions to show; ``None`` projects on the data's first two
        principal components
    :param raw: in the env's observation units instead of the normalised ones the policy sees
    :return: the matplotlib axes
    """
    import matplotlib.pyplot as plt

    data, generated = boundary_states(model, n_states, raw=raw)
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
