"""Boundary-IQL: the seed paper's boundary term on IQL's Gaussian actor."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch.distributions import Normal

from sb3_bcql.bcql.boundary import BoundaryTermMixin
from sb3_bcql.bcql.generators import gaussian_entropy
from sb3_bcql.biql.policies import BIQLPolicy
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.iql.iql import IQL


class BIQL(BoundaryTermMixin, IQL):
    """Boundary-IQL: IQL whose Gaussian policy is trained to stay uncertain at generated boundary states.

    The boundary term of the seed paper (Shen, Jiang, Tan, 2023, Algorithm 1; :class:`~sb3_bcql.BCQL` puts it on
    CQL) on IQL's actor (Kostrikov, Nair, Levine, 2021): the reference policy (by default an IQL trained first
    with this model's settings), the boundary-state generator fitted to raise the reference's entropy (Eq. 4), then
    IQL's updates with the boundary term added to the actor's advantage-weighted regression:

    ``L_pi = -E[min(exp(beta A(s, a)), w_max) log pi(a|s)] + lambda * E[relu(H_ref(s_hat) + margin - H_pi(s_hat))]``

    (``boundary_entropy_estimator="matched"``, the default), or ``- lambda * H[pi(.|s_hat)]`` (``"sampled"``, the
    paper's term read literally; ``"gaussian"``, the same in closed form), which drives the Gaussian's entropy,
    unbounded but for the clamp of its log std, far past the reference's. The entropies are those of IQL's
    Gaussian, in closed form (the actions the actor samples are clipped to the bounds; IQL's likelihood, and these
    entropies, are the Gaussian's). The Gaussian's entropy depends only on its spread, so the term acts through the
    log std: the policy is :class:`~sb3_bcql.biql.policies.BIQLPolicy`, IQL's with a state-dependent log std; a
    reference must have one too. The critics and the value function are IQL's, unchanged; ``boundary_weight=0``
    is IQL (with BIQL's policy) with the same seed, exactly.

    Takes every parameter of :class:`~sb3_bcql.iql.iql.IQL` and every boundary setting of
    :class:`~sb3_bcql.bcql.boundary.BoundaryTermMixin` (where each is documented): ``reference_policy`` (default
    ``"iql"``: an IQL trained first; ``"bc"``: IQL's Gaussian fitted by maximum likelihood; an IQL or BIQL model
    with a state-dependent spread, or a path to one), ``reference_steps``, ``reference_learning_rate``,
    ``reference_kwargs``, ``boundary_weight``, ``finetune_boundary_weight``, ``boundary_entropy_estimator``
    (``"matched"``, the default, ``"sampled"`` or ``"gaussian"``), ``boundary_entropy_samples``,
    ``boundary_entropy_margin``, ``generator_class``, ``generator_kwargs`` (the generator's ``entropy_estimator``
    defaults to ``"gaussian"``, this actor's entropy), ``generator_steps`` and ``generator_batch_size``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": BIQLPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = ("boundary_weight", "expectile")
    _saved_state_dicts: ClassVar[tuple[str, ...]] = (*IQL._saved_state_dicts, "generator", "reference_network")
    _unsaved: ClassVar[tuple[str, ...]] = (*IQL._unsaved, "reference_policy_spec", "_fit_progress")
    _backbone: ClassVar[type[OfflineAlgorithm]] = IQL
    _actor_kind: ClassVar[str] = "gaussian"
    _bc_policy_class: ClassVar[type[BasePolicy]] = BIQLPolicy
    _boundary_terms: ClassVar[tuple[str, ...]] = ("sampled", "matched", "gaussian")
    #: the Gaussian's entropy is unbounded but for the log std's clamp: the literal term drives it there
    #: (benchmarks/results/boundary_backbones_*.md), the hinge stops at the reference's
    _default_boundary_term: ClassVar[str] = "matched"
    _generator_defaults: ClassVar[dict[str, str]] = {"entropy_estimator": "gaussian"}

    @classmethod
    def _check_actor_settings(cls, policy_kwargs: dict[str, Any]) -> None:
        if policy_kwargs.get("state_dependent_std", True) is not True:
            raise ValueError(
                "BIQL needs a state-dependent log std (policy_kwargs=dict(state_dependent_std=True), the default): "
                "with one spread for every state the policy's entropy is the same everywhere, and the boundary term "
                "could only widen it everywhere."
            )

    # ------------------------------------------------------------------ the Gaussian actor's entropies
    def _boundary_actor_params(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean, log_std, _ = self.actor.get_action_dist_params(states)
        return mean, log_std

    def _entropy(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        return gaussian_entropy(log_std)

    def _entropy_estimate(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        if self.boundary_entropy_estimator == "gaussian":
            return gaussian_entropy(log_std)
        # "sampled": -mean_m log pi(a_m|s) over reparameterised actions of the Gaussian (unclipped, as its density)
        std = log_std.exp()
        noise = th.randn((self.boundary_entropy_samples, *mean.shape), device=mean.device, dtype=mean.dtype)
        actions = mean + std * noise
        return -Normal(mean, std, validate_args=False).log_prob(actions).sum(-1).mean(0)

    def _mean_action(self, mean: th.Tensor) -> th.Tensor:
        return mean  # IQL's mean is tanh(mu(s)) already
