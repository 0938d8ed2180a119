"""Test fixtures built on ccdt_jax.random_scenario."""

from __future__ import annotations

import numpy as np

import ccdt_jax as cj


def random_scenario(seed: int, *, n_followers: int = 4, n_leaders: int = 2, p: int = 2,
                    q: int = 3, sizes=(2, 3, 4), dos=True) -> cj.Scenario:
    """Small, mixed sizes and input counts (m_i = p or p + 1), DoS on [0.3 + k, 0.7 + k)."""
    return cj.random_scenario(
        n_followers, seed=seed, n_leaders=n_leaders, output_size=p, leader_state_size=q,
        state_sizes=sizes, extra_inputs=(0, 1), edges_per_follower=1,
        dos=None if dos else cj.DoSSchedule(),
    )


def randomize_state(state, seed: int):
    """The same pytree with every leaf replaced by random numbers (ρ̂ kept positive)."""
    import jax

    rng = np.random.default_rng(seed)
    leaves, treedef = jax.tree_util.tree_flatten(state)
    new = [np.asarray(rng.normal(size=np.shape(leaf))) for leaf in leaves]
    out = jax.tree_util.tree_unflatten(treedef, new)
    groups = tuple(
        type(g)(g.plant_state, g.regulator_solution_estimate, np.abs(g.adaptive_gain),
                np.abs(g.control_energy))
        for g in out.groups
    )
    return type(out)(out.leader_states, out.leader_model_estimate, out.state_estimate, groups)
