"""The padded program shapes (ccdt_jax._program_shapes) and the one build per program
key (ccdt_jax._program_cache): horizons of one bucket share their compiled programs, the
repeats change no number, and two threads asking for one program build it once."""

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax import _program_cache
from ccdt_jax._metrics import reduce_metrics
from ccdt_jax._program_shapes import (
    jump_times,
    padded_length,
    padded_switch_count,
    padded_switches,
    padded_times,
)


def test_padded_lengths_by_hand():
    assert [padded_length(n) for n in (1, 2, 64, 65, 201, 251, 256, 257, 4096)] == [
        64, 64, 64, 128, 256, 256, 256, 512, 4096]
    assert [padded_length(n) for n in (4097, 8192, 8193, 200_001)] == [
        8192, 8192, 12288, 200_704]
    assert [padded_switch_count(n) for n in (0, 1, 8, 9, 17)] == [8, 8, 8, 16, 24]
    np.testing.assert_array_equal(padded_times([0.0, 0.5, 1.0])[:4], [0.0, 0.5, 1.0, 1.0])
    assert padded_times([0.0, 0.5, 1.0]).shape == (64,)
    assert np.all(padded_times(np.linspace(0, 2, 201))[201:] == 2.0)
    s = padded_switches(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert s.shape == (8, 2) and np.all(np.isinf(s[2:])) and s[1, 1] == 4.0
    assert padded_switches([1.0], 16).shape == (16,)
    np.testing.assert_array_equal(jump_times([1.0, 2.0, np.inf, np.inf], 10.0),
                                  [1.0, 2.0, 11.0, 12.0])


def test_repeated_last_times_change_no_metric():
    rng = np.random.default_rng(0)
    ts = np.linspace(0.0, 3.0, 31)
    e, eps = rng.random((31, 4, 2)), rng.random((31, 4, 2))
    upsilon = np.abs(np.linspace(1.0, -1.0, 31))[:, None] * np.ones((31, 2))
    energy = rng.random((4, 2))
    padded = padded_times(ts)

    def repeat(a):
        return np.concatenate([a, np.repeat(a[-1:], padded.size - ts.size, axis=0)])

    plain = reduce_metrics(jnp.asarray(ts), e, eps, upsilon, energy, 1.0, 0.05)
    again = reduce_metrics(jnp.asarray(padded), repeat(e), repeat(eps), repeat(upsilon),
                           energy, 1.0, 0.05)
    for name in ("measured_ultimate_bound", "epsilon_measured_bound", "previous_window_bound",
                 "max_containment_error", "final_containment_error",
                 "leader_model_settling_time", "control_effort"):
        np.testing.assert_array_equal(getattr(again, name), getattr(plain, name), name)


def test_horizons_of_one_bucket_share_the_compiled_solve():
    """t_final 2 and 2.5 s (201 and 251 saved times, both padded to 256; both under 8
    DoS switches): the second run compiles nothing, and returns its own grid."""
    first = cj.run(cj.load_scenario("example1", ["t_final=2.0"]), seed=3)
    longer = cj.load_scenario("example1", ["t_final=2.5"])
    second = cj.run(longer, seed=3)
    assert second.solver_stats["compile_s"] == 0.0
    np.testing.assert_array_equal(second.ts, longer.simulation.output_times)
    assert second.observation.containment_error.shape[0] == 251
    assert first.ts.shape == (201,) and first.ok and second.ok
    # The longer run passes through the shorter one's end: its first 2 s are the same run.
    np.testing.assert_allclose(second.observation.containment_error[:201],
                               first.observation.containment_error, rtol=1e-6, atol=1e-9)


def test_two_threads_asking_for_one_program_build_it_once(monkeypatch):
    monkeypatch.setattr(_program_cache, "_COMPILED", type(_program_cache._COMPILED)())
    traced = []
    ready = threading.Barrier(2)

    def program(x):
        traced.append(1)
        return jnp.sin(x) * 2.0

    def ask():
        ready.wait()
        return _program_cache.compile_program(program, jnp.arange(3.0))

    results: list = []
    threads = []
    for _ in range(2):
        out: list = []
        results.append(out)
        threads.append(threading.Thread(target=lambda out=out: out.append(ask())))
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(traced) == 1
    (a, _), (b, _) = results[0][0], results[1][0]
    assert a is b
    np.testing.assert_allclose(a(jnp.arange(3.0)), 2.0 * np.sin(np.arange(3.0)))


@pytest.mark.parametrize("overrides", [["t_final=1.5"], ["t_final=1.5", "dos.periodic=default"]])
def test_a_padded_run_equals_the_plain_solve_of_its_own_grid(overrides):
    """Independent of the padding: `cj.solve` (the Python API's solve of the unpadded
    grid and switch list, with its own step control) gives the same trajectory, DoS
    masks included, to the tolerances."""
    scenario = cj.load_scenario("example1", overrides)
    result = cj.run(scenario)
    params = cj.build_params(scenario, result.design)
    y0 = cj.build_initial_state(scenario, params, scenario.initial.seed)
    sim = scenario.simulation
    ts = jnp.asarray(sim.output_times)
    sol = cj.solve(params, y0, ts, rtol=sim.rtol, atol=sim.atol)
    plain = jax.vmap(cj.observe, in_axes=(0, 0, None))(ts, sol.ys, params)
    np.testing.assert_array_equal(result.observation.under_attack, plain.under_attack)
    np.testing.assert_allclose(result.observation.containment_error,
                               plain.containment_error, rtol=1e-5, atol=1e-7)
