"""Planning to a depth dp (Model, eq. FE; Appendix 'More sophisticated case'; Algorithm 6)."""

from .fast import plan_fast
from .problem import ImaginedPath, Plan, PlanningProblem, cost_terms, replay_path, subject_cost
from .reference import plan_reference

__all__ = ["ImaginedPath", "Plan", "PlanningProblem", "cost_terms", "plan_fast", "plan_reference", "replay_path",
           "subject_cost"]
