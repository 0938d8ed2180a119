"""The single-layer baseline: the same loop, with no twin layer.

The observers (EQ15) and estimators (EQ200) run on data sent over the CPL, so
the CPL attacks reach them; the regulator solvers, adaptive controllers and plants are
unchanged. What each attack adds to follower i's couplings:

- FDI on a link j → i: the received estimate is ζ_j + δ_ij(t), so the estimator
  coupling gains Σ_j d_ij(t) δ_ij(t) (and Σ_k d_ik(t) δ_ik(t) for leader links); the
  links' DoS cuts apply to it too. δ_ij(t) = bias + slope·t.
- Camouflage attacker l, with weight c_il: Σ_l c_il(x_l − ζ_i) in the estimator and
  Σ_l c_il([S_l; R] − Υ̂_i) in the observer (the paper's Σ_l c_il(y_l − ȳ_{i,i})); the
  attacker's own link is not cut by DoS.

The twin-layer scheme is [`vector_field`][ccdt_jax.vector_field], which reads none of this;
both are the lane field's (`ccdt_jax._dynamics._lanes`), with and without these terms.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float
from .._scenario import Scenario
from ._params import ClosedLoopParams, ClosedLoopState


class CPLAttackParams(eqx.Module):
    """The CPL attacks, reduced to what they add per follower.

    They enter the estimator coupling of equation 200 and the observer coupling of
    EQ15 (the paper's EQ xi2). Axes: N followers, q leader states, C camouflage
    attackers.

    Attributes:
        fdi_bias: (N, q) Σ over follower i's FDI'd links that DoS cuts of
            weight × bias (a_ij or g_ik times the bias of δ_ij); multiplied by the link
            state 1 − `under_attack` at each time.
        fdi_slope: (N, q) the same sum of weight × slope (δ_ij(t) = bias + slope·t).
        fdi_bias_uncut: (N, q) `fdi_bias` over the FDI'd links DoS leaves up (never
            multiplied by the link state).
        fdi_slope_uncut: (N, q) `fdi_slope` over the links DoS leaves up.
        camouflage_S: (C, q, q) each attacker's dynamics S_l (ẋ_l = S_l x_l).
        camouflage_weights: (N, C) c_il, the weight of attacker l's link to follower i
            (not cut by DoS).
    """

    fdi_bias: Float[Array, "N q"]
    fdi_slope: Float[Array, "N q"]
    fdi_bias_uncut: Float[Array, "N q"]
    fdi_slope_uncut: Float[Array, "N q"]
    camouflage_S: Float[Array, "C q q"]
    camouflage_weights: Float[Array, "N C"]


class SingleLayerParams(eqx.Module):
    """The closed loop's parameters and the CPL attacks on the baseline.

    Attributes:
        loop: the twin-layer `ClosedLoopParams` (plants, gains, graph, DoS).
        attacks: the `CPLAttackParams` the baseline's observers and estimators receive.
    """

    loop: ClosedLoopParams
    attacks: CPLAttackParams

    @property
    def dos_switch_times(self):
        return self.loop.dos_switch_times


class SingleLayerState(eqx.Module):
    """The closed loop's state and the camouflage attackers' states x_l (C, q).

    Attributes:
        loop: the `ClosedLoopState` of the leaders, observers, estimators and followers.
        attacker_states: (C, q) the camouflage attackers' states x_l.
    """

    loop: ClosedLoopState
    attacker_states: Float[Array, "C q"]


def build_cpl_attacks(scenario: Scenario) -> tuple[CPLAttackParams, np.ndarray]:
    """The baseline's attack parameters and the attackers' initial states.

    Args:
        scenario: the validated scenario; reads its `[[fdi]]` and `[[camouflage]]`
            tables, the graph's weights and the DoS link masks (`dos.edges`).

    Returns:
        The pair (`CPLAttackParams`, x_l(0)): the attacks as arrays and the attackers'
        initial states, a (C, q) numpy array (C = 0 without camouflage).

    Raises:
        ScenarioError: an FDI or camouflage table does not resolve (an unknown sender,
            receiver or target, a non-positive weight, an S_l of the wrong size); a
            validated scenario has passed these checks already.
    """
    followers = [f.name for f in scenario.followers]
    leaders = list(scenario.leaders.names)
    N, q = scenario.n_followers, scenario.leaders.state_size
    A, G = scenario.graph.adjacency, scenario.graph.pinning
    cut_A, cut_G = scenario.dos_edge_masks
    bias, slope = np.zeros((2, N, q)), np.zeros((2, N, q))
    for k, attack in enumerate(scenario.fdi):
        sender, is_leader, receiver, b, s = attack.resolve(followers, leaders, q, f"fdi.{k}")
        weight = G[receiver, sender] if is_leader else A[receiver, sender]
        cut = cut_G[receiver, sender] if is_leader else cut_A[receiver, sender]
        for part, share in ((0, cut), (1, 1.0 - cut)):
            bias[part, receiver] += share * weight * b
            slope[part, receiver] += share * weight * s
    C = len(scenario.camouflage)
    S_c, W, x0 = np.zeros((C, q, q)), np.zeros((N, C)), np.zeros((C, q))
    for c, attacker in enumerate(scenario.camouflage):
        targets, weights, x0[c], S_c[c] = attacker.resolve(followers, scenario.leaders.S,
                                                          f"camouflage.{c}")
        W[targets, c] = weights
    params = CPLAttackParams(jnp.asarray(bias[0]), jnp.asarray(slope[0]), jnp.asarray(bias[1]),
                             jnp.asarray(slope[1]), jnp.asarray(S_c), jnp.asarray(W))
    return params, x0
