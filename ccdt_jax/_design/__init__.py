from ._assumptions import (
    StableLeaderWarning as StableLeaderWarning,
    check_assumptions as check_assumptions,
    regulator_rank_deficient_eigenvalues as regulator_rank_deficient_eigenvalues,
    stabilizable as stabilizable,
)
from ._graph import (
    psi_bar as psi_bar,
    theta_omega as theta_omega,
    unreachable_followers as unreachable_followers,
)
from ._synthesis import (
    Design as Design,
    FollowerDesign as FollowerDesign,
    care_gain as care_gain,
    estimator_riccati as estimator_riccati,
    regulator_matrices as regulator_matrices,
    rescale_theorem_G as rescale_theorem_G,
    synthesize as synthesize,
    theorem1_mu1_bound as theorem1_mu1_bound,
    theorem3_mu3_bound as theorem3_mu3_bound,
    theorem_G as theorem_G,
    uub_bounds as uub_bounds,
)
