"""The closed loop, written once: a block of runs laid out in lanes, the twin layer shared.

Every command integrates this field: a sweep's block, the tuner's training block, and a
single run, which is a block of one lane (`ccdt_jax._dynamics._vector_field` gives it the
single-run signatures of [`vector_field`][ccdt_jax.vector_field]).

**Lanes.** `jax.vmap` of a single-run field puts the batch first and turns every small
matrix product into a batched dot of tiny matrices, which XLA's CPU backend runs poorly.
Here the equations are written for a whole block with the runs as the trailing
("lane") axis of every array: products with matrices the block shares (A_i, B_i, C_i,
K_i, P_iB_i, the adjacency) are single dots whose long free axis is the lanes, and
products of two per-lane quantities (Π̂_iŜ_i, Ŝ_iζ_i, ...) are broadcast-multiply-sums
that XLA fuses into loops along the contiguous lane axis.

**Shared lanes.** The twin layer never reads the cyber-physical layer. The leaders
(EQ1), the leader-model observers Υ̂_i (EQ15) and the regulator-equation solvers Π̂_i,
Γ̂_i (EQ48) have rates that depend only on S, R, the graph, the DoS schedule, μ1, μ3 and
their own initial values: not on x_i, ζ_i, ρ̂_i, the actuation attack, μ2, ω, d̄ or G.
So the block state has two lane counts:

- `SharedLaneState`, one *shared lane* per distinct twin-layer configuration
  (μ1, μ3, DoS schedule) in the block: one lane in a Monte Carlo sweep;
- `RunLaneState`, one *run lane* per run: ζ_i, x_i, ρ̂_i and the effort.

Run lane r reads shared lane `configuration[r]`. How it reads is static
(`LaneParams.sharing`): a broadcast when there is one shared lane, the identity when
every run is its own configuration (the all-lanes layout, "sharing off"), a gather
otherwise.

**The single layer.** The baseline of ``ccdt compare`` runs the observers and estimators
on CPL data ([`single_layer_vector_field`][ccdt_jax.single_layer_vector_field]), and the same split
holds: camouflage's c_il([S_l; R] − Υ̂_i) in the observers and the attackers' own states x_l
read no per-run state, so they live on the shared lanes (camouflage is then part of a
configuration); FDI on the estimators' data and camouflage's c_il(x_l − ζ_i) are per run.
The twin layer is the single layer with no CPL attack (`LaneCPLAttacks` absent).

**Coordinates.** Each state is held as its deviation from a reference, chosen statically
(`LaneParams.coordinates`). In the original coordinates the reference is zero: the fields
hold Υ̂_i, Ŷ_i, ζ_i and x_i. In the error coordinates it is the exact one: the fields hold
Υ̃_i = Υ̂_i − Υ, Ỹ_i = Ŷ_i − Y_i (Y_i the exact solution of EQ10), ζ̃_i = ζ_i − Σ_k W_ik x_k
and, in place of x_i, the tracking error ε_i = x_i − Π̂_iζ_i (EQ58); the leaders and the
attackers keep their own states. Every error is then a state or a sum of products of a
small number with a large one, never a difference of two large ones, so the errors keep
their relative precision while unstable leaders grow (see
``_dynamics/_error_coordinates.py`` for the derivation). One set of equations serves both:
the terms that a zero reference removes are left out statically.

The one-lane field is tested against the plain-NumPy transcription of the paper (both
layers, and in error coordinates; ``tests/reference_numpy.py``), and a block against its
runs one lane each to 1e-12, with one and with several shared lanes.
"""

from __future__ import annotations

import math
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Float, Int, Shaped
from ._dos import under_attack
from ._params import ClosedLoopParams, ClosedLoopState, FollowerGroup, FollowerGroupState
from ._single_layer import CPLAttackParams
from ._terms import adaptive_gain_rate, attack_waveform, neighbour_disagreement

#: How run lanes read their shared lane.
SHARING_MODES = ("broadcast", "gather", "identity")
#: The coordinates a block's state can be held in (see the module's text).
COORDINATES = ("original", "error")


class LaneGroup(FollowerGroup):
    """A follower group's parameters in a block: the plant matrices shared by the block,
    the attack's slope and offset per run (g, m, B).

    The attack's waveform (sinusoid and knot values) is shared by the block in a sweep,
    and per run (a trailing lane axis) when every run brings its own attack, as
    falsification candidates do (`per_run_waveform`); the knot times are always shared.
    `M` is the regulator equations' matrix [A B; C 0] of EQ48, built once.
    """

    M: Float[Array, "g np nm"]


class LaneCPLAttacks(eqx.Module):
    """The CPL attacks of a block of single-layer runs (see
    [`CPLAttackParams`][ccdt_jax.CPLAttackParams]).

    - Per run lane (B), FDI as it enters ζ_i' (EQ200), already through μ2 G:
      `fdi_bias`, `fdi_slope` are μ2 G Σ_j d_ij bias_ij and μ2 G Σ_j d_ij slope_ij over
      the links DoS cuts (multiplied by the link state), `fdi_bias_uncut`,
      `fdi_slope_uncut` the same over the others (None when DoS cuts every link); each
      (N, q, B), zero for twin-layer runs.
    - Per shared lane (S): `camouflage_weights` c_il (N, C, S), zero for twin-layer
      configurations, and what of camouflage does not change in time, computed once:
      `camouflage_total` Σ_l c_il (N, S) and `camouflage_model` Σ_l c_il [S_l; R]
      (N, p+q, q, S).
    - Shared by the block: `camouflage_S`, each attacker's dynamics (C, q, q).
    """

    fdi_bias: Float[Array, "N q B"]
    fdi_slope: Float[Array, "N q B"]
    fdi_bias_uncut: Float[Array, "N q B"] | None
    fdi_slope_uncut: Float[Array, "N q B"] | None
    camouflage_S: Float[Array, "C q q"]
    camouflage_weights: Float[Array, "N C S"]
    camouflage_total: Float[Array, "N S"]
    camouflage_model: Float[Array, "N pq q S"]


class LaneParams(ClosedLoopParams):
    """[`ClosedLoopParams`][ccdt_jax.ClosedLoopParams] for a block (`groups` are `LaneGroup`).

    - Per shared lane (S): `mu1`, `mu3`, `dos_switch_times` (switches, S).
    - Per run lane (B): `mu2`, `omega`, `dbar`, `G` (q, q, B), the groups' attack
      slopes and offsets (g, m, B), and `configuration`, the shared lane each run reads.
    - Shared by the block: the leader model, the graph, the plant matrices, the DoS
      link masks and the containment weights.
    - The groups' attack waveforms: shared, or per run (see `LaneGroup`).
    - `sharing` (static): "broadcast" (S = 1), "identity" (S = B, run r reads lane r)
      or "gather".
    - `cpl_attacks`: the CPL attacks on single-layer runs, or None (every run twin layer).
    - `coordinates` (static): "original" or "error", what the block's state holds (see the
      module's text).
    - `target_coupling_under_attack` (N, M), in error coordinates when DoS cuts only some
      links: T with c_i(Σ_k W_ik x_k) = Σ_k T_ik x_k while DoS is on (that coupling is
      exactly zero while it is off); None otherwise.
    """

    configuration: Int[Array, " B"] = eqx.field(kw_only=True)
    sharing: str = eqx.field(static=True, default="identity", kw_only=True)
    cpl_attacks: LaneCPLAttacks | None = eqx.field(default=None, kw_only=True)
    coordinates: str = eqx.field(static=True, default="original", kw_only=True)
    target_coupling_under_attack: Float[Array, "N M"] | None = eqx.field(default=None,
                                                                          kw_only=True)

    @property
    def error_coordinates(self) -> bool:
        return self.coordinates == "error"

    @property
    def batch_size(self) -> int:
        return self.mu2.shape[-1]

    @property
    def shared_lanes(self) -> int:
        return self.mu1.shape[-1]

    def read_shared(
        self, x: Shaped[Array, "... S"]
    ) -> Shaped[Array, "... S"] | Shaped[Array, "... B"]:
        """The shared-lane array `x` as each run lane sees it (a trailing axis of 1 or B)."""
        return read_shared(x, self.configuration, self.sharing)


class SharedLaneState(eqx.Module):
    """The twin layer and the regulator solvers, one lane per configuration.

    - `leader_states`: x_k (EQ1), (M, q, S).
    - `leader_model_estimate`: Υ̂_i = [Ŝ_i; R̂_i] (EQ15), (N, p+q, q, S).
    - `regulator_solution_estimate`: per group, Ŷ_i = [Π̂_i; Γ̂_i] (EQ48), (g, n+m, q, S).
    - `attacker_states`: the camouflage attackers' x_l, (C, q, S); None in a block with
      no camouflage attacker (so a twin-layer block's state is what it always was).
    """

    leader_states: Float[Array, "M q S"]
    leader_model_estimate: Float[Array, "N pq q S"]
    # per group (g, n+m, q, S): n and m differ between groups
    regulator_solution_estimate: tuple[Array, ...]
    attacker_states: Float[Array, "C q S"] | None = None


class RunGroupLaneState(eqx.Module):
    """One follower group's per-run state: x_i (EQ2), ρ̂_i (EQ65), ∫‖u_i‖² dt."""

    plant_state: Float[Array, "g n B"]
    adaptive_gain: Float[Array, "g B"]
    control_energy: Float[Array, "g B"]


class RunLaneState(eqx.Module):
    """The per-run state: ζ_i (EQ200) and each group's CPL state."""

    state_estimate: Float[Array, "N q B"]
    groups: tuple[RunGroupLaneState, ...]


class BlockState(eqx.Module):
    """A block's state: `shared` lanes (configurations) and `runs` lanes."""

    shared: SharedLaneState
    runs: RunLaneState


class RowState(eqx.Module):
    """A `BlockState` packed by `LaneRows`: every shared-lane array stacked into one
    (rows, S) array and every run-lane array into one (rows, B) array."""

    shared: Float[Array, "rows_shared S"]
    runs: Float[Array, "rows_runs B"]


class LaneRows(eqx.Module):
    """The layout of a block state as two (rows, lanes) arrays, for the solver's loop.

    A Runge-Kutta step combines, scales and checks its state leaf by leaf; on the CPU
    each of those is an operation of its own inside the solve's loop, whatever its
    size. Packed, the state is one array per lane kind, and so is every combination of
    the step; the field unpacks it (slices and reshapes that XLA folds into the
    field's own loops). The lane axis stays last, so `BlockNorm`'s per-run norm reads a
    `RowState` as it reads a `BlockState`.
    """

    shared_tree: object = eqx.field(static=True)
    shared_shapes: tuple = eqx.field(static=True)
    runs_tree: object = eqx.field(static=True)
    runs_shapes: tuple = eqx.field(static=True)

    @classmethod
    def of(cls, block: BlockState) -> LaneRows:
        """The layout of `block` (its shapes only)."""
        shared, shared_tree = jax.tree_util.tree_flatten(block.shared)
        runs, runs_tree = jax.tree_util.tree_flatten(block.runs)
        return cls(shared_tree, tuple(tuple(x.shape) for x in shared),
                   runs_tree, tuple(tuple(x.shape) for x in runs))

    def pack(self, block: BlockState) -> RowState:
        """`block` as a `RowState`."""
        return RowState(_stack_rows(jax.tree_util.tree_leaves(block.shared)),
                        _stack_rows(jax.tree_util.tree_leaves(block.runs)))

    def unpack(self, rows: RowState) -> BlockState:
        """The `BlockState` that `pack` made `rows` of."""
        return BlockState(_split_rows(rows.shared, self.shared_tree, self.shared_shapes),
                          _split_rows(rows.runs, self.runs_tree, self.runs_shapes))


def _stack_rows(leaves) -> Array:
    return jnp.concatenate([jnp.reshape(x, (-1, x.shape[-1])) for x in leaves], axis=0)


def _split_rows(rows: Array, tree, shapes):
    leaves, start = [], 0
    for shape in shapes:
        count = math.prod(shape[:-1])
        leaves.append(jnp.reshape(rows[start:start + count], shape))
        start += count
    return jax.tree_util.tree_unflatten(tree, leaves)


def read_shared(x: Shaped[Array, "... S"], configuration: Int[Array, " B"],
                sharing: str) -> Shaped[Array, "... S"] | Shaped[Array, "... B"]:
    """Shared lanes as the run lanes read them: a broadcast (x keeps its trailing axis
    of S = 1), the identity (S = B), or a gather by `configuration` (to B)."""
    if sharing in ("broadcast", "identity"):
        return x
    return jnp.take(x, configuration, axis=-1)


def sharing_mode(configuration: np.ndarray, shared_lanes: int) -> str:
    """The static way run lanes read shared lanes, from the host-side map."""
    configuration = np.asarray(configuration)
    if shared_lanes == 1:
        return "broadcast"
    if shared_lanes == configuration.shape[0] and np.array_equal(
            configuration, np.arange(shared_lanes)):
        return "identity"
    return "gather"


def _lanes(x):
    return jnp.moveaxis(jnp.asarray(x), 0, -1)


def _waveform_lanes(x, shared_ndim: int):
    """A waveform leaf as the lanes read it: shared as it is, or per run (a leading batch
    axis, one more than `shared_ndim`) moved to the lane axis."""
    return _lanes(x) if jnp.ndim(x) > shared_ndim else x


def _regulator_matrix(g):
    """M_i = [[A_i, B_i], [C_i, 0]] of EQ48, stacked over a group."""
    zeros = jnp.zeros(g.C.shape[:2] + (g.B.shape[2],))
    return jnp.concatenate([jnp.concatenate([g.A, g.B], axis=2),
                            jnp.concatenate([g.C, zeros], axis=2)], axis=1)


def representatives(configuration: np.ndarray, shared_lanes: int) -> np.ndarray:
    """For each shared lane, the first run that reads it; a lane that no run reads (the
    padding of a block with fewer configurations) copies lane 0's first run."""
    configuration = np.asarray(configuration)
    first = np.full(shared_lanes, -1)
    for run in range(configuration.shape[0] - 1, -1, -1):
        first[configuration[run]] = run
    return np.where(first < 0, first[0], first)


def lane_params(batch: ClosedLoopParams, configuration: np.ndarray | None = None,
                shared_lanes: int | None = None,
                cpl_attacks: CPLAttackParams | None = None, *,
                coordinates: str = "original",
                target_coupling_under_attack: ArrayLike | None = None) -> LaneParams:
    """Lane layout of params whose per-run leaves carry a leading batch axis.

    **Arguments:**

    - `batch`: a [`ClosedLoopParams`][ccdt_jax.ClosedLoopParams] whose gains (μ1, μ2, μ3, ω, d̄), G
    and group
      attack leaves have a leading batch axis over the runs, and whose other leaves are
      shared; its DoS switch times are either shared (switches,) or per run
      (B, switches).
    - `configuration`: the shared lane of each run (host integers); runs on one lane
      must have the same μ1, μ3 and DoS schedule. Default: every run its own lane.
    - `shared_lanes`: the number of shared lanes (default: ``max(configuration) + 1``).
    - `cpl_attacks`: for single-layer runs, a [`CPLAttackParams`][ccdt_jax.CPLAttackParams] whose
    FDI and
      camouflage-weight leaves carry a leading batch axis (zero for twin-layer runs;
      runs on one lane must have the same camouflage weights) and whose `camouflage_S`
      is shared. Default: every run twin layer.
    - `coordinates`: "original" or "error" (see the module's text); the error coordinates
      need the groups' exact `regulator_solution` and, when DoS cuts only some links,
      `target_coupling_under_attack` (N, M) (see `LaneParams`).
    """
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
    needs_target = coordinates == "error" and not batch.dos_cuts_every_link
    if needs_target and target_coupling_under_attack is None:
        raise ValueError("the error coordinates of a DoS that cuts only some links need "
                         "target_coupling_under_attack")
    B = int(np.shape(batch.mu2)[0])
    configuration = np.arange(B) if configuration is None else np.asarray(configuration)
    S = int(configuration.max()) + 1 if shared_lanes is None else int(shared_lanes)
    first = representatives(configuration, S)
    switches = (batch.dos_switch_times if jnp.ndim(batch.dos_switch_times) == 2
                else jnp.broadcast_to(batch.dos_switch_times,
                                      (B,) + batch.dos_switch_times.shape))
    groups = tuple(
        LaneGroup(index=g.index, has_sine=g.has_sine, A=g.A, B=g.B, C=g.C,
                  M=_regulator_matrix(g), K=g.K, PB=g.PB,
                  attack_slope=_lanes(g.attack_slope), attack_offset=_lanes(g.attack_offset),
                  attack_amplitude=_waveform_lanes(g.attack_amplitude, 2),
                  attack_frequency=_waveform_lanes(g.attack_frequency, 2),
                  attack_phase=_waveform_lanes(g.attack_phase, 2),
                  attack_knot_times=g.attack_knot_times,
                  attack_knot_values=_waveform_lanes(g.attack_knot_values, 3),
                  regulator_solution=g.regulator_solution)
        for g in batch.groups
    )
    return LaneParams(
        S=batch.S, R=batch.R, adjacency=batch.adjacency, pinning=batch.pinning,
        mu1=jnp.asarray(batch.mu1)[first], mu3=jnp.asarray(batch.mu3)[first],
        dos_switch_times=_lanes(jnp.asarray(switches)[first]),
        mu2=jnp.asarray(batch.mu2), omega=jnp.asarray(batch.omega),
        dbar=jnp.asarray(batch.dbar), G=_lanes(batch.G),
        configuration=jnp.asarray(configuration, dtype=jnp.int32),
        containment_weights=batch.containment_weights, groups=groups,
        dos_adjacency_mask=batch.dos_adjacency_mask, dos_pinning_mask=batch.dos_pinning_mask,
        dos_cuts_every_link=batch.dos_cuts_every_link,
        sharing=sharing_mode(configuration, S),
        cpl_attacks=None if cpl_attacks is None else _lane_cpl_attacks(
            cpl_attacks, batch, first),
        coordinates=coordinates,
        target_coupling_under_attack=(jnp.asarray(target_coupling_under_attack)
                                      if needs_target else None),
    )


def _lane_cpl_attacks(cpl: CPLAttackParams, batch: ClosedLoopParams,
                      first: np.ndarray) -> LaneCPLAttacks:
    """FDI through each run's μ2 G, once, outside the solve: it then adds to ζ_i' after
    the coupling's product with G, so the hot loop reads two arrays and fuses as the
    twin layer's does."""
    mu2, G = jnp.asarray(batch.mu2), jnp.asarray(batch.G)  # (B,), (B, q, q)

    def through_G(v):  # (B, N, q) -> (N, q, B)
        return _lanes(jnp.einsum("r,rab,rib->ria", mu2, G, jnp.asarray(v)))

    uncut = not batch.dos_cuts_every_link
    S_c = jnp.asarray(cpl.camouflage_S)
    W = _lanes(jnp.asarray(cpl.camouflage_weights)[first])  # (N, C, S)
    upsilon_c = jnp.concatenate(
        [S_c, jnp.broadcast_to(batch.R, (S_c.shape[0],) + batch.R.shape)], axis=1)
    return LaneCPLAttacks(
        fdi_bias=through_G(cpl.fdi_bias), fdi_slope=through_G(cpl.fdi_slope),
        fdi_bias_uncut=through_G(cpl.fdi_bias_uncut) if uncut else None,
        fdi_slope_uncut=through_G(cpl.fdi_slope_uncut) if uncut else None,
        camouflage_S=S_c, camouflage_weights=W, camouflage_total=W.sum(axis=1),
        camouflage_model=jnp.einsum("icL,cab->iabL", W, upsilon_c))


def to_block_state(states: ClosedLoopState, configuration: np.ndarray | None = None,
                   shared_lanes: int | None = None,
                   attacker_states: Float[ArrayLike, "B C q"] | None = None) -> BlockState:
    """A block state from single-run states stacked on a leading batch axis.

    Each shared lane takes the twin-layer and solver state of its first run (and its
    camouflage attackers' states x_l, when `attacker_states` is given: none otherwise).
    """
    B = int(states.state_estimate.shape[0])
    configuration = np.arange(B) if configuration is None else np.asarray(configuration)
    S = int(configuration.max()) + 1 if shared_lanes is None else int(shared_lanes)
    first = representatives(configuration, S)
    shared = SharedLaneState(
        leader_states=_lanes(states.leader_states[first]),
        leader_model_estimate=_lanes(states.leader_model_estimate[first]),
        regulator_solution_estimate=tuple(_lanes(g.regulator_solution_estimate[first])
                                          for g in states.groups),
        attacker_states=(None if attacker_states is None or np.shape(attacker_states)[1] == 0
                         else _lanes(jnp.asarray(attacker_states)[first])),
    )
    runs = RunLaneState(
        state_estimate=_lanes(states.state_estimate),
        groups=tuple(RunGroupLaneState(_lanes(g.plant_state), _lanes(g.adaptive_gain),
                                       _lanes(g.control_energy)) for g in states.groups),
    )
    return BlockState(shared, runs)


def from_block_state(block: BlockState, params: LaneParams,
                     lane: int | None = None) -> ClosedLoopState:
    """The single-run states of every run lane, stacked on a leading batch axis; or, with
    `lane`, that run lane's state alone (a single run's shapes)."""
    B = params.batch_size

    def per_run(x):  # (..., S) -> (B, ...), or that lane's (...)
        x = params.read_shared(x)
        x = jnp.broadcast_to(x, x.shape[:-1] + (B,))
        return jnp.moveaxis(x, -1, 0) if lane is None else x[..., lane]

    def runs(x):
        return jnp.moveaxis(x, -1, 0) if lane is None else x[..., lane]

    groups = tuple(
        FollowerGroupState(plant_state=runs(g.plant_state),
                           regulator_solution_estimate=per_run(Y),
                           adaptive_gain=runs(g.adaptive_gain),
                           control_energy=runs(g.control_energy))
        for g, Y in zip(block.runs.groups, block.shared.regulator_solution_estimate))
    return ClosedLoopState(leader_states=per_run(block.shared.leader_states),
                           leader_model_estimate=per_run(block.shared.leader_model_estimate),
                           state_estimate=runs(block.runs.state_estimate), groups=groups)


def _upsilon(params: LaneParams) -> Float[Array, "pq q"]:
    return jnp.concatenate([params.S, params.R], axis=0)


def containment_target(params: LaneParams, leader_states) -> Float[Array, "N q S"]:
    """Σ_k W_ik x_k of every follower, per shared lane (EQ13's target of ζ_i)."""
    return jnp.einsum("ik,kaL->iaL", params.containment_weights, leader_states)


def to_error_lanes(block: BlockState, params: LaneParams) -> BlockState:
    """A block state held in the original coordinates, in the error coordinates: the
    exact change of variables of the module's text (Υ̃, Ỹ, ζ̃ and ε_i in place of x_i)."""
    read = params.read_shared
    shared, runs = block.shared, block.runs
    zeta = runs.state_estimate
    groups = []
    for group, gs, Y in zip(params.groups, runs.groups, shared.regulator_solution_estimate):
        members, n = np.asarray(group.index), group.state_size
        eps = gs.plant_state - per_lane_matvec(read(Y)[:, :n], zeta[members])
        groups.append(RunGroupLaneState(eps, gs.adaptive_gain, gs.control_energy))
    return BlockState(
        SharedLaneState(
            leader_states=shared.leader_states,
            leader_model_estimate=(shared.leader_model_estimate
                                   - _upsilon(params)[None, :, :, None]),
            regulator_solution_estimate=tuple(
                Y - g.regulator_solution[..., None]
                for g, Y in zip(params.groups, shared.regulator_solution_estimate)),
            attacker_states=shared.attacker_states),
        RunLaneState(zeta - read(containment_target(params, shared.leader_states)),
                     tuple(groups)))


def from_error_lanes(block: BlockState, params: LaneParams) -> BlockState:
    """The inverse of `to_error_lanes`: a block state in the error coordinates, in the
    original ones (x_i = ε_i + Π̂_iζ_i: large numbers again, for checks and plots)."""
    read = params.read_shared
    shared, runs = block.shared, block.runs
    Y_hat = tuple(Y + g.regulator_solution[..., None]
                  for g, Y in zip(params.groups, shared.regulator_solution_estimate))
    zeta = runs.state_estimate + read(containment_target(params, shared.leader_states))
    groups = []
    for group, gs, Y in zip(params.groups, runs.groups, Y_hat):
        members, n = np.asarray(group.index), group.state_size
        x = gs.plant_state + per_lane_matvec(read(Y)[:, :n], zeta[members])
        groups.append(RunGroupLaneState(x, gs.adaptive_gain, gs.control_energy))
    return BlockState(
        SharedLaneState(shared.leader_states,
                        shared.leader_model_estimate + _upsilon(params)[None, :, :, None],
                        Y_hat, shared.attacker_states),
        RunLaneState(zeta, tuple(groups)))


def _shared_matmul(M, X):
    """Σ_j M[g, i, j] X[g, j, ..., L]: one dot per group, the lanes as its long axis."""
    return jnp.einsum("gij,gj...->gi...", M, X)


# Products of two per-lane quantities are unrolled over their (small, static) contracted
# axis: XLA's CPU backend fuses the chain of multiply-adds into one loop along the lanes,
# about 8x faster than a reduction over a middle axis or a batched dot_general. The
# factors may have a trailing lane axis of 1 (a broadcast shared lane) or of B.


def per_lane_matmul(X, Y):
    """Σ_k X[g, i, k, L] Y[g, k, l, L]."""
    return sum(X[:, :, k, None, :] * Y[:, None, k, :, :] for k in range(X.shape[2]))


def per_lane_matmul_transposed(X, Y) -> Array:
    """Σ_k X[g, i, k, L] Y[g, l, k, L], i.e. X Yᵀ per lane."""
    # An array, not sum's 0: the contracted axis is never empty.
    return cast(Array, sum(X[:, :, k, None, :] * Y[:, None, :, k, :] for k in range(X.shape[2])))


def per_lane_matvec(X, v):
    """Σ_k X[g, i, k, L] v[g, k, L]."""
    return sum(X[:, :, k, :] * v[:, None, k, :] for k in range(X.shape[2]))


def lane_attack(t, group: LaneGroup) -> Float[Array, "g m B"]:
    """χ_i(t) of EQ9 for every run: a per-run ramp plus the waveform (the block's, or
    each run's own)."""
    value = group.attack_slope * t + group.attack_offset
    waveform = attack_waveform(t, group)
    if waveform is None:
        return value
    return value + (waveform if waveform.ndim == value.ndim else waveform[..., None])


def lane_control(t, params: LaneParams, group: LaneGroup, eps, Gamma, rho, zeta):
    """‖B_iᵀP_iε_i‖, χ̂_i, K_iε_i, u_i = Γ̂_iζ_i + K_iε_i − χ̂_i and χ_i of a group for every
    run (EQ58–EQ65), from its tracking error ε_i: the one control law of the field and of
    the observation (its gains read from `params` here).

    `Gamma` is the group's Γ̂_i as the run lanes read it (lane axis 1 or B).
    """
    s_vec = jnp.einsum("gnm,gnb->gmb", group.PB, eps)
    s_norm = jnp.sqrt(jnp.sum(s_vec**2, axis=1))
    chi_hat = s_vec * (rho / (s_norm + params.omega[None, :]))[:, None, :]
    K_eps = jnp.einsum("gmn,gnb->gmb", group.K, eps)
    u = per_lane_matvec(Gamma, zeta) + K_eps - chi_hat
    return s_norm, chi_hat, K_eps, u, lane_attack(t, group)


def _coupling(params: LaneParams, link, values, pinned_of):
    """Σ_j d_ij(t)(v_j − v_i) + Σ_k d_ik(t)(v_k − v_i) with `link` (1 − DoS) per lane.

    The couplings are linear in the link weights: the links DoS cuts are scaled by the
    per-lane link state, the others (with `dos.edges`) are always up. `pinned_of(P)` is
    Σ_k P_ik v_k, or None where the leaders' values are zero (a deviation's).
    """
    def part(A, P):
        pinned = pinned_of(P)
        return neighbour_disagreement(A, P, values, 0.0 if pinned is None else pinned)

    lanes = (1,) * (values.ndim - 1) + (-1,)
    if params.dos_cuts_every_link:
        return link.reshape(lanes) * part(params.adjacency, params.pinning)
    cut_A = params.adjacency * params.dos_adjacency_mask
    cut_P = params.pinning * params.dos_pinning_mask
    return (link.reshape(lanes) * part(cut_A, cut_P)
            + part(params.adjacency - cut_A, params.pinning - cut_P))


class SharedTerms(eqx.Module):
    """What the run lanes read of the shared lanes' rates, per shared lane.

    - `link` (S,): 1 − DoS.
    - `S_hat` (N, q, q, S): Ŝ_i; `S_error`: Ŝ_i − S in error coordinates (None otherwise).
    - Per group, in error coordinates (empty otherwise): `residual`, E1 = A_iΠ̂_i +
      B_iΓ̂_i − Π̂_iŜ_i of EQ48, and `Pi_rate`, Π̂_i', both (g, n, q, S).
    """

    link: Float[Array, " S"]
    S_hat: Float[Array, "N q q S"]
    S_error: Float[Array, "N q q S"] | None
    residual: tuple[Array, ...]  # per group (g, n, q, S)
    Pi_rate: tuple[Array, ...]  # per group (g, n, q, S)


def shared_rates(t, shared: SharedLaneState,
                 params: LaneParams) -> tuple[SharedLaneState, SharedTerms]:
    """d/dt of the shared lanes: leaders (EQ1), observers (EQ15), solvers (EQ48), in the
    block's coordinates; and what the run lanes read of them (`SharedTerms`)."""
    q = params.S.shape[0]
    error = params.error_coordinates
    link = 1.0 - jax.vmap(under_attack, in_axes=(None, 1))(t, params.dos_switch_times)
    upsilon = _upsilon(params)
    d_leaders = jnp.einsum("ab,kbL->kaL", params.S, shared.leader_states)
    U = shared.leader_model_estimate  # (N, p+q, q, S): Υ̂_i, or Υ̃_i
    # The leaders' Υ pinned against Υ̂_i; against Υ̃_i the pinned value Υ − Υ is zero.
    coupling = _coupling(
        params, link, U,
        lambda P: None if error
        else P.sum(axis=1)[:, None, None, None] * upsilon[None, :, :, None])
    cpl = params.cpl_attacks
    x_c = shared.attacker_states
    d_attackers = None if x_c is None else jnp.zeros_like(x_c)
    if cpl is not None and x_c is not None:
        # Camouflage in the single layer's observers: Σ_l c_il([S_l; R] − Υ̂_i), with
        # Υ̂_i = Υ + Υ̃_i in error coordinates.
        model = cpl.camouflage_model
        if error:
            model = model - cpl.camouflage_total[:, None, None, :] * upsilon[None, :, :, None]
        coupling = coupling + (model - cpl.camouflage_total[:, None, None, :] * U)
        d_attackers = jnp.einsum("cab,cbL->caL", cpl.camouflage_S, x_c)
    dU = params.mu1[None, None, None, :] * coupling
    S_error = U[:, :q] if error else None
    S_hat = params.S[None, :, :, None] + U[:, :q] if error else U[:, :q]
    R_hat = U[:, q:]  # R̂_i, or R̃_i
    d_Y, residuals, Pi_rates = [], [], []
    for group, Y in zip(cast(tuple[LaneGroup, ...], params.groups),
                        shared.regulator_solution_estimate):
        members = np.asarray(group.index)
        n = group.state_size
        Sh, Rh = S_hat[members], R_hat[members]
        # EQ48 as two shared products with M_i: E = M_iŶ − [Π̂Ŝ; R̂] and
        # Ŷ' = −μ3(M_iᵀE − [E1Ŝᵀ; 0]) (see regulator_solver_rate for the derivation).
        # In error coordinates (Ŷ = Y + Ỹ, Ŝ = S + S̃, M_iY = [ΠS; R] by EQ10):
        # E = M_iỸ − [Π̃Ŝ + ΠS̃; R̃].
        top = per_lane_matmul(Y[:, :n], Sh)
        if error:
            Pi = group.regulator_solution[:, :n]
            top = top + _shared_matmul(Pi, cast(Array, S_error)[members])
        E = _shared_matmul(group.M, Y) - jnp.concatenate([top, Rh], axis=1)
        correction = per_lane_matmul_transposed(E[:, :n], Sh)
        zeros = jnp.zeros((correction.shape[0], Y.shape[1] - n) + correction.shape[2:])
        rate = -params.mu3[None, None, None, :] * (
            _shared_matmul(jnp.swapaxes(group.M, 1, 2), E)
            - jnp.concatenate([correction, zeros], axis=1))
        d_Y.append(rate)
        if error:
            residuals.append(E[:, :n])
            Pi_rates.append(rate[:, :n])
    terms = SharedTerms(link, S_hat, S_error, tuple(residuals), tuple(Pi_rates))
    return SharedLaneState(d_leaders, dU, tuple(d_Y), d_attackers), terms


def run_rates(t, state: BlockState, params: LaneParams, terms: SharedTerms) -> RunLaneState:
    """d/dt of the run lanes: estimators (EQ200), controllers (EQ58–EQ65), plants (or
    tracking errors), in the block's coordinates."""
    q = params.S.shape[0]
    error = params.error_coordinates
    read = params.read_shared
    shared = state.shared
    S_hat = read(terms.S_hat)  # (N, q, q, 1 or B)
    link = read(terms.link)
    z_state = state.runs.state_estimate  # (N, q, B): ζ_i, or ζ̃_i
    if error:
        target = read(containment_target(params, shared.leader_states))
        zeta = target + z_state
        # c_i(ζ) = c_i(ζ̃) + c_i(Σ_k W_ik x_k); the second is zero while DoS is off (the
        # definition of W) and when it cuts every link, T x otherwise.
        coupling = _coupling(params, link, z_state, lambda P: None)
        T = params.target_coupling_under_attack
        if T is not None:
            coupling = coupling + (1.0 - link)[None, None, :] * read(
                jnp.einsum("ik,kaL->iaL", T, shared.leader_states))
    else:
        zeta = z_state
        coupling = _coupling(params, link, zeta, lambda P: read(
            jnp.einsum("ik,kaL->iaL", P, shared.leader_states)))
    cpl = params.cpl_attacks
    if cpl is not None and shared.attacker_states is not None:
        # The single layer's estimators: camouflage's Σ_l c_il(x_l − ζ_i).
        attackers = jnp.einsum("icL,caL->iaL", cpl.camouflage_weights, shared.attacker_states)
        coupling = (coupling + read(attackers)
                    - read(cpl.camouflage_total)[:, None, :] * zeta)
    G_coupling = sum(params.G[None, :, b, :] * coupling[:, None, b, :] for b in range(q))

    def with_fdi(x):
        # FDI on the received estimates, through μ2 G (see LaneCPLAttacks): the links DoS
        # cuts carry it only while they are up.
        if cpl is None:
            return x
        x = x + link[None, None, :] * (cpl.fdi_bias + cpl.fdi_slope * t)
        if cpl.fdi_bias_uncut is not None:
            x = x + cpl.fdi_bias_uncut + cpl.fdi_slope_uncut * t
        return x

    coupled = params.mu2[None, None, :] * G_coupling
    if error:  # ζ̃' = Ŝζ̃ + S̃ Σ_k W_ik x_k + (ζ' − Ŝζ)
        drive = with_fdi(coupled)  # ζ_i' − Ŝ_iζ_i
        d_zeta = (per_lane_matvec(S_hat, z_state) + drive
                  + per_lane_matvec(read(cast(Array, terms.S_error)), target))
    else:
        drive = None
        d_zeta = with_fdi(per_lane_matvec(S_hat, zeta) + coupled)
    d_groups = []
    for k, (group, gs, Y) in enumerate(zip(cast(tuple[LaneGroup, ...], params.groups),
                                           state.runs.groups,
                                           shared.regulator_solution_estimate)):
        members = np.asarray(group.index)
        n = group.state_size
        Y_hat = read(Y)
        if error:
            Y_hat = group.regulator_solution[..., None] + Y_hat
            eps = gs.plant_state
        else:
            eps = gs.plant_state - per_lane_matvec(Y_hat[:, :n], zeta[members])
        s_norm, chi_hat, K_eps, u, attack = lane_control(
            t, params, group, eps, Y_hat[:, n:], gs.adaptive_gain, zeta[members])
        if error:
            # ε' = A_iε + B_i(K_iε − χ̂_i + χ_i) + E1ζ_i − Π̂_i(ζ_i' − Ŝ_iζ_i) − Π̂_i'ζ_i
            d_plant = (_shared_matmul(group.A, eps)
                       + _shared_matmul(group.B, K_eps - chi_hat + attack)
                       + per_lane_matvec(read(terms.residual[k]), zeta[members])
                       - per_lane_matvec(Y_hat[:, :n], cast(Array, drive)[members])
                       - per_lane_matvec(read(terms.Pi_rate[k]), zeta[members]))
        else:
            d_plant = (_shared_matmul(group.A, gs.plant_state)
                       + _shared_matmul(group.B, u + attack))
        d_groups.append(RunGroupLaneState(
            plant_state=d_plant,
            adaptive_gain=adaptive_gain_rate(s_norm, params.omega[None, :],
                                             params.dbar[None, :]),
            control_energy=jnp.sum(u**2, axis=1),
        ))
    return RunLaneState(d_zeta, tuple(d_groups))


def lane_vector_field(t, state: BlockState, params: LaneParams) -> BlockState:
    """[`vector_field`][ccdt_jax.vector_field] for a block of runs, in the block's coordinates
    (`LaneParams.coordinates`): the shared lanes once per configuration, the run lanes once
    per run; t is the block's (scalar) time."""
    d_shared, terms = shared_rates(t, state.shared, params)
    return BlockState(d_shared, run_rates(t, state, params, terms))
