"""The batch (lane-layout) closed loop is the single-run closed loop, run by run."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._dynamics import from_lanes, lane_params, lane_vector_field_t, to_lanes

from helpers import attack_library_scenario, random_scenario, randomize_state


def _stack(trees):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


@pytest.mark.parametrize("name", ["example2", "random", "attack_library"])
def test_lane_vector_field_matches_the_single_run_one(name):
    scenario = {"example2": lambda: cj.load_scenario("example2"),
                "random": lambda: random_scenario(5),
                "attack_library": lambda: attack_library_scenario(5)}[name]()
    design = cj.synthesize(scenario)
    base = cj.build_params(scenario, design)
    rng = np.random.default_rng(0)
    runs = 5
    # Every per-run leaf differs between runs, the DoS schedules included.
    singles = []
    for r in range(runs):
        scale = rng.uniform(0.5, 2.0)
        p = eqx.tree_at(
            lambda p: (p.mu1, p.mu2, p.mu3, p.omega, p.dbar, p.G, p.dos_switch_times),
            base,
            (base.mu1 * scale, base.mu2 / scale, base.mu3 * scale, base.omega * scale,
             base.dbar * scale, base.G * scale, base.dos_switch_times + 0.1 * r),
        )
        p = eqx.tree_at(lambda p: tuple(g.attack_slope for g in p.groups), p,
                        tuple(g.attack_slope * scale for g in base.groups))
        singles.append(p)
    batch = eqx.tree_at(
        lambda p: (p.mu1, p.mu2, p.mu3, p.omega, p.dbar, p.G, p.dos_switch_times),
        base, tuple(jnp.stack([getattr(p, k) for p in singles]) for k in
                    ("mu1", "mu2", "mu3", "omega", "dbar", "G", "dos_switch_times")))
    batch = eqx.tree_at(
        lambda p: tuple(g.attack_slope for g in p.groups) + tuple(g.attack_offset
                                                                  for g in p.groups),
        batch,
        tuple(jnp.stack([p.groups[k].attack_slope for p in singles])
              for k in range(len(base.groups)))
        + tuple(jnp.stack([p.groups[k].attack_offset for p in singles])
                for k in range(len(base.groups))))
    states = [randomize_state(cj.build_initial_state(scenario, base, seed=r), r)
              for r in range(runs)]
    ts = jnp.asarray(rng.uniform(0.0, 3.0, runs))  # one time per run, some under DoS
    got = from_lanes(jax.jit(lane_vector_field_t)(ts, to_lanes(_stack(states)),
                                                   lane_params(batch)))
    want = _stack([cj.vector_field(ts[r], states[r], singles[r]) for r in range(runs)])
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
