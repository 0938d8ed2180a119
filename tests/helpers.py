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


def attack_library_scenario(seed: int, **kwargs) -> cj.Scenario:
    """`random_scenario` with every attack kind: ramp, ramp + sinusoid, random and sampled
    piecewise-linear actuation attacks; DoS on only some links; FDI and camouflage."""
    import dataclasses

    base = random_scenario(seed, **kwargs)
    rng = np.random.default_rng(seed + 7)
    kinds = []
    for i, f in enumerate(base.followers):
        m = f.input_size
        slope, offset = f.attack.slope, f.attack.offset
        choice = i % 4
        if choice == 1:
            attack = cj.ActuationAttack(slope, offset, kind="ramp_sine",
                                        amplitude=rng.uniform(0.1, 0.5, m),
                                        frequency=rng.uniform(0.2, 1.0, m),
                                        phase=rng.uniform(0, 3, m))
        elif choice == 2:
            attack = cj.ActuationAttack(slope, offset, kind="random_pwl", max_slope=0.3,
                                        interval=0.37, seed=seed)
        elif choice == 3:
            times = np.sort(rng.uniform(0, 4, 5))
            attack = cj.ActuationAttack(slope, offset, kind="samples", times=times,
                                        values=rng.normal(size=(5, m)))
        else:
            attack = f.attack
        kinds.append(dataclasses.replace(f, attack=attack))
    names = [f.name for f in base.followers]
    leaders = list(base.leaders.names)
    A, G = base.graph.adjacency, base.graph.pinning
    links = ([(names[j], names[i]) for i in range(len(names)) for j in np.flatnonzero(A[i])]
             + [(leaders[k], names[i]) for i in range(len(names)) for k in np.flatnonzero(G[i])])
    cut = tuple(links[::2])
    fdi = tuple(cj.FDIAttack(s, r, rng.normal(size=base.leaders.state_size).tolist(), 0.1 * k)
                for k, (s, r) in enumerate(links[::3]))
    camouflage = (cj.CamouflageAttacker("C1", (names[0], names[-1]),
                                        rng.normal(size=base.leaders.state_size).tolist(),
                                        [0.7, 1.3]),)
    dos = dataclasses.replace(base.dos, edges=cut)
    return dataclasses.replace(base, followers=tuple(kinds), dos=dos, fdi=fdi,
                               camouflage=camouflage)
