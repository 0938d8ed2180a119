"""The jitted vector field agrees with a plain NumPy transcription of the paper."""

import jax
import numpy as np
import pytest

import ccdt_jax as cj

from helpers import random_scenario, randomize_state
from reference_numpy import ReferenceLoop, reference_state_from_jax, vec


def _setup(seed, **kwargs):
    scenario = random_scenario(seed, **kwargs)
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    state = randomize_state(cj.build_initial_state(scenario, params), seed + 100)
    return scenario, design, params, state, ReferenceLoop(scenario, design)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("t", [0.1, 0.5, 1.35, 2.72])
def test_vector_field_matches_numpy_transcription(seed, t):
    scenario, design, params, state, ref = _setup(seed)
    assert len(params.groups) >= 2, "the random scenario should mix follower shapes"
    got = jax.jit(cj.vector_field)(t, state, params)
    want = ref.rhs_state(t, reference_state_from_jax(ref, state, params))
    got_ref = reference_state_from_jax(ref, got, params)
    for key in ("xk", "U", "z", "x", "D", "rho", "E"):
        for i, (a, b) in enumerate(zip(got_ref[key], want[key])):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10, err_msg=f"{key}[{i}]")


def test_dos_cuts_every_twin_layer_edge():
    """Under attack, EQ15 stops and EQ200 reduces to ζ_i' = Ŝ_i ζ_i."""
    scenario, design, params, state, ref = _setup(3)
    t = 0.5  # inside [0.3, 0.7)
    assert scenario.dos.under_attack(t) == 1.0
    d = cj.vector_field(t, state, params)
    np.testing.assert_array_equal(np.asarray(d.leader_model_estimate), 0.0)
    q = scenario.leaders.state_size
    S_hat = np.asarray(state.leader_model_estimate)[:, :q, :]
    np.testing.assert_allclose(np.asarray(d.state_estimate),
                               np.einsum("iab,ib->ia", S_hat, np.asarray(state.state_estimate)),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_observed_containment_error_matches_eq13(seed):
    scenario, design, params, state, ref = _setup(seed)
    obs = cj.observe(1.0, state, params)
    st = reference_state_from_jax(ref, state, params)
    np.testing.assert_allclose(np.asarray(obs.containment_error), ref.containment_error(st),
                               rtol=1e-10, atol=1e-10)
    for i in range(scenario.n_followers):
        eps, s, chi_hat, u, chi = ref.controller(1.0, st, i)
        n, m = eps.shape[0], u.shape[0]
        np.testing.assert_allclose(np.asarray(obs.tracking_error)[i, :n], eps, atol=1e-10)
        np.testing.assert_allclose(np.asarray(obs.control_input)[i, :m], u, atol=1e-10)
        np.testing.assert_allclose(np.asarray(obs.compensation)[i, :m], chi_hat, atol=1e-10)
        assert np.all(np.isnan(np.asarray(obs.tracking_error)[i, n:]))


def test_regulator_solution_is_a_fixed_point_of_eq48():
    """At Υ̂_i = Υ and Ŷ_i = [Π_i; Γ_i] (EQ10), the solver EQ48 is at rest."""
    scenario, design, params, state, ref = _setup(1)
    upsilon = np.vstack([scenario.leaders.S, scenario.leaders.R])
    N = scenario.n_followers
    groups = tuple(
        type(gs)(gs.plant_state, np.asarray(g.regulator_solution), gs.adaptive_gain,
                 gs.control_energy)
        for g, gs in zip(params.groups, state.groups)
    )
    exact = type(state)(state.leader_states, np.broadcast_to(upsilon, (N,) + upsilon.shape),
                        state.state_estimate, groups)
    d = cj.vector_field(0.0, exact, params)
    for dg in d.groups:
        np.testing.assert_allclose(np.asarray(dg.regulator_solution_estimate), 0.0, atol=1e-12)
    for i, fd in enumerate(design.followers):
        residual = fd.Phi @ vec(np.vstack([fd.Pi, fd.Gamma])) - vec(
            np.vstack([np.zeros((scenario.followers[i].state_size, scenario.leaders.state_size)),
                       scenario.leaders.R]))
        assert np.abs(residual).max() < 1e-10


def test_an_attack_that_starts_at_time_zero_is_handled():
    """[0, 0.2) then communication: the mask, and a short solve against DOP853."""
    scenario = cj.load_scenario("example1", ["dos.periodic.start=0.0",
                                             "dos.periodic.duration=0.2", "t_final=2.5"])
    params = cj.build_params(scenario, cj.synthesize(scenario))
    for t, attacked in ((0.0, 1.0), (0.1, 1.0), (0.2, 0.0), (1.5, 0.0), (2.1, 1.0)):
        assert float(cj.under_attack(t, params.dos_switch_times)) == attacked, t
    result = cj.run(scenario)
    ref = ReferenceLoop(scenario, result.design)
    y0 = ref.pack(reference_state_from_jax(ref, cj.build_initial_state(scenario, params),
                                           params))
    ys = ref.solve(y0, result.ts, rtol=1e-10, atol=1e-12)
    want = ref.containment_error(ref.unpack(ys[-1]))
    np.testing.assert_allclose(result.observation.containment_error[-1], want, atol=1e-6)
