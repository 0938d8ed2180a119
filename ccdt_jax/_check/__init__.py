"""The paper's conditions: DoS measures (Definitions 2, 3) and Assumptions 1–5,
Theorems 1–3 evaluated for a scenario (``ccdt check``)."""

from ._conditions import (
    check_scenario as check_scenario,
    theorem2_search as theorem2_search,
    theorem_tau_a as theorem_tau_a,
)
from ._dos_measures import least_T0 as least_T0, schedule_measures as schedule_measures
