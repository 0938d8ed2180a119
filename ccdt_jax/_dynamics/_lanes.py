"""The closed loop with the batch of runs as the trailing ("lane") axis of every array.

`jax.vmap` of :func:`vector_field` puts the batch first and turns every small matrix
product into a batched dot of tiny matrices, which XLA's CPU backend runs poorly
(DESIGN: about 4 runs/s for Example 2). Here the same equations are written once more
for a whole batch: products with matrices shared by the batch (A_i, B_i, C_i, K_i,
P_iB_i, the adjacency) are single dots whose long free axis is the batch, and products
of two per-run quantities (Π̂_iŜ_i, Ŝ_iζ_i, ...) are broadcast-multiply-sums that
XLA fuses into loops vectorized along the contiguous batch axis.

The two formulations are tested against each other to 1e-12.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float
from ._dos import under_attack
from ._params import ClosedLoopParams, ClosedLoopState
from ._vector_field import _neighbour_disagreement, attack_signal


class LaneGroup(eqx.Module):
    """A follower group's parameters: shared plant matrices, per-run attack (g, m, B)."""

    index: tuple[int, ...] = eqx.field(static=True)
    has_sine: bool = eqx.field(static=True)
    A: Float[Array, "g n n"]
    B: Float[Array, "g n m"]
    C: Float[Array, "g p n"]
    M: Float[Array, "g n+p n+m"]
    K: Float[Array, "g m n"]
    PB: Float[Array, "g n m"]
    attack_slope: Float[Array, "g m B"]
    attack_offset: Float[Array, "g m B"]
    attack_amplitude: Float[Array, "g m"]
    attack_frequency: Float[Array, "g m"]
    attack_phase: Float[Array, "g m"]
    attack_knot_times: Float[Array, "g K"]
    attack_knot_values: Float[Array, "g K m"]
    regulator_solution: Float[Array, "g n+m q"]

    @property
    def state_size(self) -> int:
        return self.A.shape[-1]


class LaneParams(eqx.Module):
    """:class:`ClosedLoopParams` for a batch: gains (B,), G (q, q, B), DoS switch times
    (switches, B), attack (g, m, B); the plant, graph and leader model are shared."""

    S: Float[Array, "q q"]
    R: Float[Array, "p q"]
    adjacency: Float[Array, "N N"]
    pinning: Float[Array, "N M"]
    mu1: Float[Array, " B"]
    mu2: Float[Array, " B"]
    mu3: Float[Array, " B"]
    omega: Float[Array, " B"]
    dbar: Float[Array, " B"]
    G: Float[Array, "q q B"]
    dos_switch_times: Float[Array, "switches B"]
    containment_weights: Float[Array, "N M"]
    groups: tuple[LaneGroup, ...]
    dos_adjacency_mask: Float[Array, "N N"]
    dos_pinning_mask: Float[Array, "N M"]
    dos_cuts_every_link: bool = eqx.field(static=True, default=True)

    @property
    def batch_size(self) -> int:
        return self.mu1.shape[-1]


def _lanes(x):
    return jnp.moveaxis(jnp.asarray(x), 0, -1)


def lane_params(batch: ClosedLoopParams) -> LaneParams:
    """Lane layout of params whose per-run leaves carry a leading batch axis.

    `batch` is a :class:`ClosedLoopParams` whose gains (μ1, μ2, μ3, ω, d̄), G and
    group attack leaves have a leading batch axis, and whose other leaves are shared; its
    DoS switch times are either shared (switches,) or per run (B, switches).
    """
    def regulator_matrix(g):  # M_i = [[A_i, B_i], [C_i, 0]] of EQ48, stacked
        zeros = jnp.zeros(g.C.shape[:2] + (g.B.shape[2],))
        return jnp.concatenate([jnp.concatenate([g.A, g.B], axis=2),
                                jnp.concatenate([g.C, zeros], axis=2)], axis=1)

    groups = tuple(
        LaneGroup(index=g.index, has_sine=g.has_sine, A=g.A, B=g.B, C=g.C,
                  M=regulator_matrix(g), K=g.K, PB=g.PB,
                  attack_slope=_lanes(g.attack_slope), attack_offset=_lanes(g.attack_offset),
                  attack_amplitude=g.attack_amplitude, attack_frequency=g.attack_frequency,
                  attack_phase=g.attack_phase, attack_knot_times=g.attack_knot_times,
                  attack_knot_values=g.attack_knot_values,
                  regulator_solution=g.regulator_solution)
        for g in batch.groups
    )
    return LaneParams(
        S=batch.S, R=batch.R, adjacency=batch.adjacency, pinning=batch.pinning,
        mu1=jnp.asarray(batch.mu1), mu2=jnp.asarray(batch.mu2), mu3=jnp.asarray(batch.mu3),
        omega=jnp.asarray(batch.omega), dbar=jnp.asarray(batch.dbar), G=_lanes(batch.G),
        dos_switch_times=_lanes(batch.dos_switch_times)
        if jnp.ndim(batch.dos_switch_times) == 2
        else jnp.broadcast_to(batch.dos_switch_times[:, None],
                              batch.dos_switch_times.shape + (batch.mu1.shape[0],)),
        containment_weights=batch.containment_weights, groups=groups,
        dos_adjacency_mask=batch.dos_adjacency_mask, dos_pinning_mask=batch.dos_pinning_mask,
        dos_cuts_every_link=batch.dos_cuts_every_link,
    )


def to_lanes(states: ClosedLoopState) -> ClosedLoopState:
    """Move the leading batch axis of every state leaf to the end."""
    return jax.tree_util.tree_map(_lanes, states)


def from_lanes(states: ClosedLoopState) -> ClosedLoopState:
    """Move the trailing batch axis of every state leaf to the front."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), states)


def _shared_matmul(M, X):
    """Σ_j M[g, i, j] X[g, j, ..., B]: one dot per group, the batch as its long axis."""
    return jnp.einsum("gij,gj...->gi...", M, X)


# Products of two per-run quantities are unrolled over their (small, static) contracted
# axis: XLA's CPU backend fuses the chain of multiply-adds into one loop along the batch,
# about 8x faster than a reduction over a middle axis or a batched dot_general.


def _per_run_matmul(X, Y):
    """Σ_k X[g, i, k, B] Y[g, k, l, B]."""
    return sum(X[:, :, k, None, :] * Y[:, None, k, :, :] for k in range(X.shape[2]))


def _per_run_matmul_transposed(X, Y):
    """Σ_k X[g, i, k, B] Y[g, l, k, B], i.e. X Yᵀ per run."""
    return sum(X[:, :, k, None, :] * Y[:, None, :, k, :] for k in range(X.shape[2]))


def _per_run_matvec(X, v):
    """Σ_k X[g, i, k, B] v[g, k, B]."""
    return sum(X[:, :, k, :] * v[:, None, k, :] for k in range(X.shape[2]))


def lane_control(t, group: LaneGroup, x, Y, rho, zeta, omega):
    """ε_i, B_iᵀP_iε_i, χ̂_i, u_i and χ_i for a group, batch last (EQ58–EQ65)."""
    n = group.state_size
    Pi, Gamma = Y[:, :n], Y[:, n:]
    eps = x - _per_run_matvec(Pi, zeta)
    s_vec = jnp.einsum("gnm,gnb->gmb", group.PB, eps)
    s_norm = jnp.sqrt(jnp.sum(s_vec**2, axis=1))
    chi_hat = s_vec * (rho / (s_norm + omega[None, :]))[:, None, :]
    u = _per_run_matvec(Gamma, zeta) + jnp.einsum("gmn,gnb->gmb", group.K, eps) - chi_hat
    attack = attack_signal(t, group)
    return eps, s_norm, chi_hat, u, attack


def lane_vector_field_t(t, state: ClosedLoopState, params: LaneParams) -> ClosedLoopState:
    """:func:`vector_field` for a batch of runs in lane layout (batch on the last axis),
    with one time per run, t of shape (B,)."""
    q = params.S.shape[0]
    link = 1.0 - jax.vmap(under_attack, in_axes=(0, 1))(t, params.dos_switch_times)
    adjacency = params.adjacency
    pinning = params.pinning
    upsilon = jnp.concatenate([params.S, params.R], axis=0)

    xk = state.leader_states  # (M, q, B)
    d_leaders = jnp.einsum("ab,kbB->kaB", params.S, xk)

    # The couplings are linear in the link weights: the links DoS cuts are scaled by
    # the per-run link state, the others (with `dos.edges`) are always up.
    def coupling_of(values, pinned_of):
        def part(A, P):
            return _neighbour_disagreement(A, P, values, pinned_of(P))

        lanes = (1,) * (values.ndim - 1) + (-1,)
        if params.dos_cuts_every_link:
            return link.reshape(lanes) * part(adjacency, pinning)
        cut_A, cut_P = adjacency * params.dos_adjacency_mask, pinning * params.dos_pinning_mask
        return link.reshape(lanes) * part(cut_A, cut_P) + part(adjacency - cut_A,
                                                               pinning - cut_P)

    U = state.leader_model_estimate  # (N, p+q, q, B)
    dU = params.mu1[None, None, None, :] * coupling_of(
        U, lambda P: P.sum(axis=1)[:, None, None, None] * upsilon[None, :, :, None])
    S_hat, R_hat = U[:, :q], U[:, q:]

    zeta = state.state_estimate  # (N, q, B)
    coupling = coupling_of(zeta, lambda P: jnp.einsum("ik,kaB->iaB", P, xk))
    G_coupling = sum(params.G[None, :, b, :] * coupling[:, None, b, :] for b in range(q))
    d_zeta = _per_run_matvec(S_hat, zeta) + params.mu2[None, None, :] * G_coupling

    d_groups = []
    for group, gs in zip(params.groups, state.groups):
        members = np.asarray(group.index)
        n = group.state_size
        Sh, Rh, z = S_hat[members], R_hat[members], zeta[members]
        Y = gs.regulator_solution_estimate  # (g, n+m, q, B)
        eps, s_norm, chi_hat, u, attack = lane_control(
            t, group, gs.plant_state, Y, gs.adaptive_gain, z, params.omega)
        d_x = _shared_matmul(group.A, gs.plant_state) + _shared_matmul(group.B, u + attack)
        # EQ48 as two shared products with M_i: E = M_iŶ − [Π̂Ŝ; R̂] and
        # Ŷ' = −μ3(M_iᵀE − [E1Ŝᵀ; 0]) (see regulator_solver_rate for the derivation).
        Pi = Y[:, :n]
        E = _shared_matmul(group.M, Y) - jnp.concatenate([_per_run_matmul(Pi, Sh), Rh], axis=1)
        correction = _per_run_matmul_transposed(E[:, :n], Sh)
        zeros = jnp.zeros((correction.shape[0], Y.shape[1] - n) + correction.shape[2:])
        d_Y = -params.mu3[None, None, None, :] * (
            _shared_matmul(jnp.swapaxes(group.M, 1, 2), E)
            - jnp.concatenate([correction, zeros], axis=1))
        dbar = params.dbar[None, :]
        ratio = jnp.where(dbar > 0, s_norm / jnp.where(dbar > 0, dbar, 1.0), 1.0)
        d_rho = s_norm + 2.0 * params.omega[None, :] * jnp.minimum(1.0, ratio)
        d_groups.append(type(gs)(
            plant_state=d_x,
            regulator_solution_estimate=d_Y,
            adaptive_gain=d_rho,
            control_energy=jnp.sum(u**2, axis=1),
        ))
    return ClosedLoopState(leader_states=d_leaders, leader_model_estimate=dU,
                           state_estimate=d_zeta, groups=tuple(d_groups))
