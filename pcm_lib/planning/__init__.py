"""Planning to a depth dp (Model, eq. FE; Appendix 'More sophisticated case'; Algorithm 6)."""

from .fast import plan_fast
from .problem import Plan, PlanningProblem, subject_cost
from .reference import plan_reference

__all__ = ["Plan", "PlanningProblem", "plan_fast", "plan_reference", "subject_cost"]
