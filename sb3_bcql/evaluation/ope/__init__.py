"""Off-policy evaluation: a policy's value estimated from the data alone, and the choice of a policy by it.

- :mod:`~sb3_bcql.evaluation.ope.fqe`: fitted Q evaluation (``FQE``) and its estimate (``FQEEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.ensemble`: FQEs on bootstrap resamples of the episodes (``FQEEnsemble``), whose
  spread is the estimate's uncertainty (``EnsembleEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.importance`: per-decision weighted importance sampling and doubly robust
  (``importance_estimate``, ``ImportanceEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.policies`: its networks (``FQEPolicy``);
- :mod:`~sb3_bcql.evaluation.ope.selection`: candidates ranked by FQE (``select_policy``) and an FQE curve
  along training (``OPECallback``).
"""

from sb3_bcql.evaluation.ope.ensemble import EnsembleEstimate, FQEEnsemble
from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate
from sb3_bcql.evaluation.ope.importance import ImportanceEstimate, importance_estimate
from sb3_bcql.evaluation.ope.policies import FQEPolicy
from sb3_bcql.evaluation.ope.selection import OPECallback, PolicyRanking, RankedPolicy, select_policy

__all__ = [
    "EnsembleEstimate",
    "FQE",
    "FQEEnsemble",
    "FQEEstimate",
    "FQEPolicy",
    "ImportanceEstimate",
    "OPECallback",
    "PolicyRanking",
    "RankedPolicy",
    "importance_estimate",
    "select_policy",
]
