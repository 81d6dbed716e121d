"""Off-policy evaluation: a policy's value estimated from the data alone, and the choice of a policy by it.

- :mod:`~sb3_bcql.evaluation.ope.fqe`: fitted Q evaluation (``FQE``) and its estimate (``FQEEstimate``);
- :mod:`~sb3_bcql.evaluation.ope.policies`: its networks (``FQEPolicy``);
- :mod:`~sb3_bcql.evaluation.ope.selection`: candidates ranked by FQE (``select_policy``) and an FQE curve
  along training (``OPECallback``).
"""

from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate
from sb3_bcql.evaluation.ope.policies import FQEPolicy
from sb3_bcql.evaluation.ope.selection import OPECallback, PolicyRanking, RankedPolicy, select_policy

__all__ = ["FQE", "FQEEstimate", "FQEPolicy", "OPECallback", "PolicyRanking", "RankedPolicy", "select_policy"]
