from ._conditions import check_scenario as check_scenario, theorem2_search as theorem2_search
from ._dos_measures import (
    attack_count as attack_count,
    attack_frequency as attack_frequency,
    attack_time as attack_time,
    least_T0 as least_T0,
    pareto_curve as pareto_curve,
    schedule_measures as schedule_measures,
)
