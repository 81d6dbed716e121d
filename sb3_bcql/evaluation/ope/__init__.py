"""Off-policy evaluation: a policy's value estimated from the data alone, and the choice of a policy by it.

- :mod:`~sb3_bcql.evaluation.ope.fqe`: fitted Q evaluation (``FQE``) and its estimate (``FQEEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.ensemble`: FQEs on bootstrap resamples of the episodes (``FQEEnsemble``), whose
  spread is the estimate's uncertainty (``EnsembleEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.importance`: per-decision weighted importance sampling and doubly robust
  (``importance_estimate``, ``ImportanceEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.model_based`: learned dynamics and rewards rolled out from the data's starts
  (``DynamicsEnsemble``, ``model_based_estimate``, ``ModelBasedEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.policies`: its networks (``FQEPolicy``);
- :mod:`~sb3_bcql.evaluation.ope.selection`: candidates ranked by FQE (``select_policy``) and an FQE curve
  along training (``OPECallback``).
"""

from sb3_bcql.evaluation.ope.ensemble import EnsembleEstimate, FQEEnsemble
from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate
from sb3_bcql.evaluation.ope.importance import ImportanceEstimate, importance_estimate
from sb3_bcql.evaluation.ope.model_based import DynamicsEnsemble, ModelBasedEstimate, model_based_estimate
from sb3_bcql.evaluation.ope.policies import FQEPolicy
from sb3_bcql.evaluation.ope.selection import OPECallback, PolicyRanking, RankedPolicy, select_policy

__all__ = [
    "DynamicsEnsemble",
    "EnsembleEstimate",
    "FQE",
    "FQEEnsemble",
    "FQEEstimate",
    "FQEPolicy",
    "ImportanceEstimate",
    "ModelBasedEstimate",
    "OPECallback",
    "PolicyRanking",
    "RankedPolicy",
    "importance_estimate",
    "model_based_estimate",
    "select_policy",
]
