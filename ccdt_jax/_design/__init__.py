from ._assumptions import (
    StableLeaderWarning as StableLeaderWarning,
    check_assumptions as check_assumptions,
    detectable as detectable,
    stabilizable as stabilizable,
)
from ._graph import (
    containment_weights as containment_weights,
    laplacian as laplacian,
    psi_bar as psi_bar,
    psi_matrices as psi_matrices,
    theta_omega as theta_omega,
    unreachable_followers as unreachable_followers,
)
from ._synthesis import (
    Design as Design,
    FollowerDesign as FollowerDesign,
    care_gain as care_gain,
    estimator_riccati as estimator_riccati,
    regulator_matrices as regulator_matrices,
    synthesize as synthesize,
)
