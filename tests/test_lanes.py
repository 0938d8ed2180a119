"""A block of runs in lane layout is its runs one lane each (`cj.vector_field` and the other
single-run forms are the lane field on one lane), whether its runs share one twin-layer
lane, several, or none. The physics itself is checked against the NumPy transcription of
the paper (tests/test_vector_field.py, tests/test_attacks.py, tests/test_convergence.py)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._dynamics import (
    build_error_params,
    check_error_coordinates,
    error_coordinates_vector_field,
    to_error_coordinates,
)
from ccdt_jax._dynamics._lanes import (
    from_block_state,
    lane_params,
    lane_vector_field,
    to_block_state,
)

from helpers import attack_library_scenario, random_scenario, randomize_state


def _stack(trees):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


_WAVEFORM = ("attack_amplitude", "attack_frequency", "attack_phase", "attack_knot_values")


def _block_of_runs(scenario, configuration, per_run_waveform=False):
    """Single-run params and states for runs on the given configurations: runs on one
    configuration share μ1, μ3, the DoS schedule and the twin-layer state; every other
    per-run leaf (μ2, ω, d̄, G, attack slopes, ζ, x, ρ̂) differs between runs."""
    design = cj.synthesize(scenario)
    base = cj.build_params(scenario, design)
    rng = np.random.default_rng(0)
    n_configs = max(configuration) + 1
    config_scale = rng.uniform(0.5, 2.0, n_configs)
    config_state = [randomize_state(cj.build_initial_state(scenario, base, seed=c), 100 + c)
                    for c in range(n_configs)]
    singles, states = [], []
    for r, c in enumerate(configuration):
        scale, own = config_scale[c], rng.uniform(0.5, 2.0)
        p = eqx.tree_at(
            lambda p: (p.mu1, p.mu2, p.mu3, p.omega, p.dbar, p.G, p.dos_switch_times),
            base,
            (base.mu1 * scale, base.mu2 / own, base.mu3 * scale, base.omega * own,
             base.dbar * own, base.G * own, base.dos_switch_times + 0.1 * c),
        )
        p = eqx.tree_at(lambda p: tuple(g.attack_slope for g in p.groups), p,
                        tuple(g.attack_slope * own for g in base.groups))
        if per_run_waveform:  # each run its own sinusoid and knot values
            p = eqx.tree_at(
                lambda p: tuple(getattr(g, k) for g in p.groups for k in _WAVEFORM), p,
                tuple(getattr(g, k) * rng.uniform(0.5, 2.0, np.shape(getattr(g, k)))
                      for g in base.groups for k in _WAVEFORM))
        singles.append(p)
        mine = randomize_state(cj.build_initial_state(scenario, base, seed=r), r)
        shared = config_state[c]
        groups = tuple(eqx.tree_at(lambda g: g.regulator_solution_estimate, g,
                                   s.regulator_solution_estimate)
                       for g, s in zip(mine.groups, shared.groups))
        states.append(eqx.tree_at(
            lambda s: (s.leader_states, s.leader_model_estimate, s.groups), mine,
            (shared.leader_states, shared.leader_model_estimate, groups)))
    keys = ("mu1", "mu2", "mu3", "omega", "dbar", "G", "dos_switch_times")
    batch = eqx.tree_at(lambda p: tuple(getattr(p, k) for k in keys), base,
                        tuple(jnp.stack([getattr(p, k) for p in singles]) for k in keys))
    batch = eqx.tree_at(
        lambda p: tuple(g.attack_slope for g in p.groups) + tuple(g.attack_offset
                                                                  for g in p.groups),
        batch,
        tuple(jnp.stack([p.groups[k].attack_slope for p in singles])
              for k in range(len(base.groups)))
        + tuple(jnp.stack([p.groups[k].attack_offset for p in singles])
                for k in range(len(base.groups))))
    if per_run_waveform:
        batch = eqx.tree_at(
            lambda p: tuple(getattr(g, k) for g in p.groups for k in _WAVEFORM), batch,
            tuple(jnp.stack([getattr(p.groups[j], k) for p in singles])
                  for j in range(len(base.groups)) for k in _WAVEFORM))
    return singles, states, batch


@pytest.mark.parametrize("name", ["example2", "random", "attack_library"])
@pytest.mark.parametrize("configuration, sharing", [
    ((0, 0, 0, 0, 0), "broadcast"),      # a Monte Carlo block: one shared lane
    ((0, 0, 1, 2, 1, 2), "gather"),      # several configurations, interleaved
    ((0, 1, 2, 3), "identity"),          # sharing off: every run its own lane
])
def test_lane_vector_field_matches_the_single_run_one(name, configuration, sharing):
    scenario = {"example2": lambda: cj.load_scenario("example2"),
                "random": lambda: random_scenario(5),
                "attack_library": lambda: attack_library_scenario(5)}[name]()
    singles, states, batch = _block_of_runs(scenario, configuration)
    params = lane_params(batch, np.array(configuration))
    assert params.sharing == sharing
    assert params.shared_lanes == max(configuration) + 1
    y = to_block_state(_stack(states), np.array(configuration))
    field = jax.jit(lane_vector_field)
    for t in (0.2, 0.5, 1.3, 2.6):  # some under DoS, some not
        got = from_block_state(field(t, y, params), params)
        want = _stack([cj.vector_field(t, states[r], singles[r])
                       for r in range(len(configuration))])
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("configuration", [(0, 0, 0, 0), (0, 1, 2, 3)])
def test_lane_field_with_a_waveform_per_run_matches_the_single_run_one(configuration):
    """Falsification candidates bring their own sinusoids and knot values: the lanes then
    carry them per run, and each run is still its single-run field."""
    scenario = attack_library_scenario(5)
    singles, states, batch = _block_of_runs(scenario, configuration, per_run_waveform=True)
    params = lane_params(batch, np.array(configuration))
    assert any(g.attack_knot_values.ndim == 4 for g in params.groups)
    y = to_block_state(_stack(states), np.array(configuration))
    field = jax.jit(lane_vector_field)
    for t in (0.2, 1.3, 2.6, 7.0):  # 7.0 is past the last knot: the value is held
        got = from_block_state(field(t, y, params), params)
        want = _stack([cj.vector_field(t, states[r], singles[r])
                       for r in range(len(configuration))])
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_block_state_round_trip_keeps_every_run():
    scenario = random_scenario(3)
    _, states, batch = _block_of_runs(scenario, (0, 1, 1, 0))
    params = lane_params(batch, np.array([0, 1, 1, 0]))
    back = from_block_state(to_block_state(_stack(states), np.array([0, 1, 1, 0])), params)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(_stack(states))):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("configuration", [(0, 0, 0, 0), (0, 1, 1, 0)])
def test_packed_rows_are_the_block_state_and_its_error_norm(configuration):
    """`LaneRows` (what every solve's loop carries, `solve_lanes`): unpacking a packed
    state gives it back bit for bit, a lane's column holds that lane's numbers and no
    other's, and the per-run error norm reads the packed state as it reads the state."""
    from ccdt_jax._dynamics import LaneRows
    from ccdt_jax._simulate import BlockNorm

    scenario = random_scenario(3)  # several follower groups: several leaves of each kind
    _, states, batch = _block_of_runs(scenario, configuration)
    config = np.array(configuration)
    params = lane_params(batch, config)
    y = to_block_state(_stack(states), config)
    rows = LaneRows.of(y)
    packed = rows.pack(y)
    S, B = params.shared_lanes, len(configuration)

    def count(tree):
        return sum(x.size // x.shape[-1] for x in jax.tree_util.tree_leaves(tree))

    assert packed.shared.shape == (count(y.shared), S)
    assert packed.runs.shape == (count(y.runs), B)
    for a, b in zip(jax.tree_util.tree_leaves(rows.unpack(packed)),
                    jax.tree_util.tree_leaves(y)):
        np.testing.assert_array_equal(a, b)
    lane = rows.unpack(eqx.tree_at(lambda r: r.runs, packed, packed.runs.at[:, 1].set(0.0)))
    for a, b in zip(jax.tree_util.tree_leaves(lane.runs), jax.tree_util.tree_leaves(y.runs)):
        np.testing.assert_array_equal(a[..., 1], 0.0)
        np.testing.assert_array_equal(a[..., [0, 2, 3]], b[..., [0, 2, 3]])
    norm = BlockNorm(params.configuration, params.sharing)
    np.testing.assert_allclose(norm.per_run(packed), norm.per_run(y), rtol=1e-14)
    assert len(set(np.asarray(norm.per_run(y)).tolist())) == B  # every run its own norm


@pytest.mark.parametrize("name", ["example2", "random", "attack_library"])
@pytest.mark.parametrize("configuration", [(0, 0, 0, 0), (0, 1, 1, 2, 0, 2)])
def test_lane_single_layer_field_matches_the_single_run_one(name, configuration):
    """The single layer in lanes: per-run FDI strengths, camouflage weights and attacker
    states per configuration, and configuration 0 twin layer (no CPL attack) when there
    are several, against single_layer_vector_field run by run. The attack library's
    scenario has DoS on some links only, so FDI reaches both cut and uncut links."""
    base = {"example2": lambda: cj.load_scenario("example2"),
            "random": lambda: random_scenario(4),
            "attack_library": lambda: attack_library_scenario(4)}[name]()
    scenario, _ = cj.with_attack(base, "composite")
    singles, states, batch = _block_of_runs(scenario, configuration)
    attacks, x0 = cj.build_cpl_attacks(scenario)
    rng = np.random.default_rng(1)
    n_configs = max(configuration) + 1
    weight_scale = rng.uniform(0.5, 3.0, n_configs)
    if n_configs > 1:
        weight_scale[0] = 0.0  # a twin-layer configuration
    attacker_x = [x0 * rng.uniform(0.5, 2.0, x0.shape) for _ in range(n_configs)]
    per_run, run_attackers = [], []
    for r, c in enumerate(configuration):
        fdi = 0.0 if weight_scale[c] == 0 else rng.uniform(0.1, 10.0)
        per_run.append(eqx.tree_at(
            lambda a: (a.fdi_bias, a.fdi_slope, a.fdi_bias_uncut, a.fdi_slope_uncut,
                       a.camouflage_weights), attacks,
            (attacks.fdi_bias * fdi, attacks.fdi_slope * fdi, attacks.fdi_bias_uncut * fdi,
             attacks.fdi_slope_uncut * fdi, attacks.camouflage_weights * weight_scale[c])))
        run_attackers.append(attacker_x[c])
    assert np.abs(attacks.fdi_slope).sum() > 0 and np.abs(attacks.camouflage_weights).sum() > 0
    if name == "attack_library":
        assert np.abs(attacks.fdi_slope_uncut).sum() > 0
    stacked = _stack(per_run)
    stacked = eqx.tree_at(lambda a: a.camouflage_S, stacked, attacks.camouflage_S)
    params = lane_params(batch, np.array(configuration), cpl_attacks=stacked)
    y = to_block_state(_stack(states), np.array(configuration),
                       attacker_states=jnp.asarray(np.stack(run_attackers)))
    field = jax.jit(lane_vector_field)
    for t in (0.2, 0.5, 1.3, 2.6):  # some under DoS, some not
        d = field(t, y, params)
        got = from_block_state(d, params)
        want = [cj.single_layer_vector_field(
            t, cj.SingleLayerState(states[r], jnp.asarray(run_attackers[r])),
            cj.SingleLayerParams(singles[r], per_run[r])) for r in range(len(configuration))]
        for a, b in zip(jax.tree_util.tree_leaves(got),
                        jax.tree_util.tree_leaves(_stack([w.loop for w in want]))):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        attackers = jnp.moveaxis(params.read_shared(d.shared.attacker_states), -1, 0)
        np.testing.assert_allclose(
            jnp.broadcast_to(attackers, (len(configuration),) + x0.shape),
            np.stack([w.attacker_states for w in want]), rtol=1e-12, atol=1e-12)
        if n_configs > 1:  # the twin-layer runs are the twin-layer field
            twin = [r for r, c in enumerate(configuration) if c == 0]
            for r in twin:
                plain = cj.vector_field(t, states[r], singles[r])
                mine = jax.tree_util.tree_map(lambda x, r=r: x[r], got)
                for a, b in zip(jax.tree_util.tree_leaves(mine),
                                jax.tree_util.tree_leaves(plain)):
                    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def _error_lane_params(scenario, batch, configuration, **kwargs):
    from ccdt_jax._dynamics._error_coordinates import target_coupling_under_attack

    T = target_coupling_under_attack(scenario, np.asarray(batch.containment_weights))
    return lane_params(batch, np.array(configuration), coordinates="error",
                       target_coupling_under_attack=T, **kwargs)


@pytest.mark.parametrize("name", ["example2", "attack_library"])
@pytest.mark.parametrize("configuration", [(0, 0, 0, 0), (0, 0, 1, 2, 1, 2)])
def test_lane_field_in_error_coordinates_is_the_single_run_error_field(name, configuration):
    """The lanes in error coordinates (Υ̃, Ỹ, ζ̃, ε) against the single-run
    error_coordinates_vector_field, run by run; the attack library's scenario has DoS on
    some links only, so the target's coupling under attack (T x) is exercised."""
    from ccdt_jax._dynamics._lanes import to_error_lanes

    scenario = {"example2": lambda: cj.load_scenario("example2"),
                "attack_library": lambda: attack_library_scenario(5)}[name]()
    check_error_coordinates(scenario, cj.synthesize(scenario))  # EQ10 solved exactly
    singles, states, batch = _block_of_runs(scenario, configuration)
    params = _error_lane_params(scenario, batch, configuration)
    assert params.error_coordinates
    assert (params.target_coupling_under_attack is None) == bool(batch.dos_cuts_every_link)
    original = lane_params(batch, np.array(configuration))
    y = to_error_lanes(to_block_state(_stack(states), np.array(configuration)), original)
    field = jax.jit(lane_vector_field)
    for t in (0.2, 0.5, 1.3, 2.6):  # some under DoS, some not
        got = from_block_state(field(t, y, params), params)
        want = []
        for r in range(len(configuration)):
            ep = build_error_params(scenario, singles[r])
            want.append(error_coordinates_vector_field(
                t, to_error_coordinates(states[r], ep), ep))
        for a, b in zip(jax.tree_util.tree_leaves(got),
                        jax.tree_util.tree_leaves(_stack(want))):
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("layer", ["twin", "single"])
def test_error_lane_rates_are_the_change_of_variables_of_the_original_ones(layer):
    """Both layers, the single layer's FDI and camouflage included: d/dt of the error
    coordinates, from the original lanes' rates by the chain rule (dΥ̃ = dΥ̂, dỸ = dŶ,
    dζ̃ = dζ − W dx_k, dε = dx − dΠ̂ ζ − Π̂ dζ), is what the error lanes compute."""
    from ccdt_jax._dynamics._lanes import from_error_lanes, per_lane_matvec, to_error_lanes

    base = attack_library_scenario(4)
    scenario = cj.with_attack(base, "composite")[0] if layer == "single" else base
    configuration = (0, 1, 1, 0)
    _, states, batch = _block_of_runs(scenario, configuration)
    kwargs = {}
    attackers = None
    if layer == "single":
        attacks, x0 = cj.build_cpl_attacks(scenario)
        kwargs["cpl_attacks"] = eqx.tree_at(lambda a: a.camouflage_S,
                                            _stack([attacks] * len(configuration)),
                                            attacks.camouflage_S)
        attackers = jnp.asarray(np.stack([x0 * (1 + r) for r in range(len(configuration))]))
    original = lane_params(batch, np.array(configuration), **kwargs)
    params = _error_lane_params(scenario, batch, configuration, **kwargs)
    y = to_block_state(_stack(states), np.array(configuration), attacker_states=attackers)
    y_error = to_error_lanes(y, original)
    back = from_error_lanes(y_error, params)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(y)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    read = original.read_shared
    for t in (0.2, 0.5, 1.3):
        d = lane_vector_field(t, y, original)
        got = lane_vector_field(t, y_error, params)
        d_target = jnp.einsum("ik,kaL->iaL", original.containment_weights,
                              d.shared.leader_states)
        np.testing.assert_allclose(got.runs.state_estimate,
                                   d.runs.state_estimate - read(d_target),
                                   rtol=1e-10, atol=1e-10)
        for k, group in enumerate(original.groups):
            members, n = np.asarray(group.index), group.state_size
            zeta = y.runs.state_estimate[members]
            d_eps = (d.runs.groups[k].plant_state
                     - per_lane_matvec(read(d.shared.regulator_solution_estimate[k])[:, :n],
                                       zeta)
                     - per_lane_matvec(read(y.shared.regulator_solution_estimate[k])[:, :n],
                                       d.runs.state_estimate[members]))
            np.testing.assert_allclose(got.runs.groups[k].plant_state, d_eps,
                                       rtol=1e-10, atol=1e-10)
            for name in ("adaptive_gain", "control_energy"):
                np.testing.assert_allclose(getattr(got.runs.groups[k], name),
                                           getattr(d.runs.groups[k], name),
                                           rtol=1e-11, atol=1e-11)
            np.testing.assert_allclose(got.shared.regulator_solution_estimate[k],
                                       d.shared.regulator_solution_estimate[k],
                                       rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(got.shared.leader_model_estimate,
                                   d.shared.leader_model_estimate, rtol=1e-11, atol=1e-11)
        for a, b in zip(jax.tree_util.tree_leaves((got.shared.leader_states,
                                                   got.shared.attacker_states)),
                        jax.tree_util.tree_leaves((d.shared.leader_states,
                                                   d.shared.attacker_states))):
            np.testing.assert_array_equal(a, b)
