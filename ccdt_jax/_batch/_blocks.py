"""A block's inputs, built on the host: its lane params, initial state, masks and jumps.

A block is `block_size` consecutive runs. Its runs that share a twin-layer configuration
(μ1, μ3, DoS schedule) share one shared lane (`ccdt_jax._dynamics._lanes`); every
block of a sweep has `ctx.shared_lanes` of them, so one compiled program serves all.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Bool, Float
from .._device_pool import padded_block
from .._dynamics import (
    BlockState,
    CPLAttackParams,
    LaneParams,
    build_initial_state,
    group_attack_arrays,
    lane_params,
    representatives,
    target_coupling_under_attack,
    to_block_state,
    to_error_lanes,
)
from .._program_shapes import jump_times, padded_switches
from ._context import (
    SweepContext,
    gain_G,
    run_attack_slopes,
    run_cpl_attacks,
    run_values,
    too_stiff,
)
from ._spec import AXES, LANE_AXES


class BlockInputs(eqx.Module):
    """Everything one block's solve reads.

    - `params`, `y0`: the block's `LaneParams` and initial `BlockState`.
    - `run_active` (B,): runs to integrate; the others (flagged up front, or not part of
      this solve) are frozen at their initial state.
    - `shared_active` (S,): shared lanes that an active run reads.
    - `jump_ts`: the union of the block's DoS switch times, padded past the horizon.
    """

    params: LaneParams
    y0: BlockState
    run_active: Bool[Array, " B"]
    shared_active: Bool[Array, " S"]
    jump_ts: Float[Array, " jumps"]

    def only(self, runs: np.ndarray) -> BlockInputs:
        """The same block with only the lanes in `runs` active."""
        keep = np.zeros(self.run_active.shape[0], dtype=bool)
        keep[runs] = True
        run_active = np.asarray(self.run_active) & keep
        return eqx.tree_at(lambda b: (b.run_active, b.shared_active), self,
                           (jnp.asarray(run_active),
                            jnp.asarray(shared_readers(self.params, run_active))))


def shared_readers(params: LaneParams, run_active: np.ndarray) -> np.ndarray:
    """Shared lanes that at least one active run reads."""
    read = np.zeros(params.shared_lanes, dtype=bool)
    read[np.asarray(params.configuration)[np.asarray(run_active)]] = True
    return read


def block_layout(ctx: SweepContext, padded: np.ndarray) -> np.ndarray:
    """The shared lane of each run of a (padded) block: its configurations numbered in
    order of first appearance; every run its own lane when sharing is off."""
    if not ctx.spec.share_twin_layer:
        return np.arange(padded.shape[0])
    _, first, local = np.unique(ctx.configuration[padded], return_index=True,
                                return_inverse=True)
    order = np.argsort(np.argsort(first))
    return order[local.reshape(-1)]


def block_inputs(ctx: SweepContext, indices: np.ndarray) -> tuple[BlockInputs, np.ndarray]:
    """The `BlockInputs` of the runs `indices`, and which of them are flagged
    `too_stiff` (not integrated).

    A short last block is padded with copies of its first run (`padded_block`).
    """
    indices = np.asarray(indices)
    padded = padded_block(indices, ctx.block_size)
    rows = [run_values(ctx, int(i)) for i in padded]
    t_final = ctx.scenario.simulation.horizon_limit
    base = ctx.params
    G_cache: dict[float, np.ndarray] = {}
    Gs = []
    for r in rows:
        if r.mu2 not in G_cache:
            G_cache[r.mu2] = gain_G(ctx, r.mu2)
        Gs.append(G_cache[r.mu2])
    configuration = block_layout(ctx, padded)
    shared = ctx.shared_lanes
    first = representatives(configuration, shared)
    schedules = [rows[k].dos.switch_times(t_final) for k in first]
    switches = np.stack([padded_switches(s, ctx.jump_count) for s in schedules])
    union = np.unique(switches[np.isfinite(switches)])
    jump_ts = jump_times(padded_switches(union, ctx.jump_count), t_final)

    lanes = [AXES[k].lane for k in LANE_AXES]  # every per-run parameter, one per run
    batch = eqx.tree_at(
        lambda p: tuple(getattr(p, lane) for lane in lanes) + (p.G, p.dos_switch_times),
        base,
        tuple(jnp.asarray(np.array([getattr(r, lane) for r in rows])) for lane in lanes)
        + (jnp.asarray(np.stack(Gs)), jnp.asarray(switches[configuration])),
    )
    batch = eqx.tree_at(lambda p: p.groups, batch, _block_attacks(ctx, rows))
    cpl, attackers = _block_cpl_attacks(ctx, rows)
    coordinates = ctx.coordinates
    params = lane_params(
        batch, configuration, shared, cpl, coordinates=coordinates,
        target_coupling_under_attack=target_coupling_under_attack(
            ctx.scenario, np.asarray(base.containment_weights))
        if coordinates == "error" else None)
    states = [build_initial_state(ctx.scenario if r.scenario is None else r.scenario, base,
                                  r.seed) for r in rows]
    # to_block_state takes attacker_states through jnp.asarray: numpy is fine there.
    y0 = to_block_state(jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states),
                        configuration, shared, attackers)
    if params.error_coordinates:
        y0 = to_error_lanes(y0, params)
    stiff = np.array([too_stiff(ctx, r) for r in rows])
    run_active = ~stiff
    inputs = BlockInputs(params, y0, jnp.asarray(run_active),
                         jnp.asarray(shared_readers(params, run_active)), jnp.asarray(jump_ts))
    return inputs, stiff[: len(indices)]


def _block_attacks(ctx: SweepContext, rows) -> tuple:
    """The groups of a block's params with per-run actuation attacks (EQ9): each slope
    and offset with a leading batch axis (the scenario's slope times the run's
    `attack_scale`, turned by its `attack_direction`: `run_attack_slopes`); when runs
    bring scenarios of their own, their whole attacks, the waveform included, per run
    (the slopes by `run_attack_slopes` too)."""
    base = ctx.params
    if all(r.scenario is None for r in rows):
        size = len(rows)
        per_run = [run_attack_slopes(ctx.scenario, r) for r in rows]
        slopes = [np.stack([np.stack([s[i] for i in g.index]) for s in per_run])
                  for g in base.groups]
        return tuple(eqx.tree_at(
            lambda g: (g.attack_slope, g.attack_offset), g,
            (jnp.asarray(slope),
             jnp.broadcast_to(g.attack_offset, (size,) + g.attack_offset.shape)))
            for g, slope in zip(base.groups, slopes))
    per_run = ("attack_slope", "attack_offset", "attack_amplitude", "attack_frequency",
               "attack_phase", "attack_knot_values")
    groups = []
    for g in base.groups:
        scenarios = [ctx.scenario if r.scenario is None else r.scenario for r in rows]
        arrays = [group_attack_arrays(sc, g.index) for sc in scenarios]
        for a, sc, r in zip(arrays, scenarios, rows):
            slopes = run_attack_slopes(sc, r)
            a["attack_slope"] = np.stack([slopes[i] for i in g.index])
        if any(a["attack_knot_times"].shape != g.attack_knot_times.shape
               or not np.array_equal(a["attack_knot_times"], g.attack_knot_times)
               for a in arrays):
            raise ValueError("runs of one block must share their attacks' knot times")
        groups.append(eqx.tree_at(
            lambda g: tuple(getattr(g, k) for k in per_run), g,
            tuple(jnp.asarray(np.stack([a[k] for a in arrays])) for k in per_run)))
    return tuple(groups)


def _block_cpl_attacks(ctx: SweepContext, rows) -> tuple[CPLAttackParams | None,
                                                         np.ndarray | None]:
    """The CPL attacks of a block's runs, stacked on a leading batch axis (None when the
    sweep runs only the twin layer), and the attackers' initial states (B, C, q)."""
    if ctx.cpl_attacks is None:
        return None, None
    per_run = [run_cpl_attacks(ctx, r) for r in rows]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)),
                                     *(p for p, _ in per_run))
    cpl = eqx.tree_at(lambda p: p.camouflage_S, stacked,
                      jnp.asarray(per_run[0][0].camouflage_S))  # shared by the block
    return cpl, np.stack([x0 for _, x0 in per_run])
