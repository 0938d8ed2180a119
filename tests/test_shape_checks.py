"""jaxtyping's runtime shape checks (with beartype) on the closed loop, as diffrax runs them.

Every function and equinox Module of ``ccdt_jax._dynamics`` is checked against its
annotations while the single-run field, the block (lane) field and a real run and sweep
go through them. The import hook has to be installed before ccdt_jax is imported, so each
check runs in a fresh interpreter.
"""

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("beartype")

HOOKED = textwrap.dedent("""
    from jaxtyping import install_import_hook
    with install_import_hook("ccdt_jax._dynamics", "beartype.beartype"):
        import ccdt_jax as cj
        import ccdt_jax._dynamics
    import jax, jax.numpy as jnp, numpy as np, equinox as eqx
    from ccdt_jax._dynamics._lanes import lane_params, lane_vector_field, to_block_state
    import os
    from ccdt_jax import _program_cache
    if os.environ.get("CCDT_CACHE_DIR"):
        # XLA's compiles from the session's cache (tests/conftest.py); not the exported
        # programs, which would skip the tracing that the checks run in.
        _program_cache.enable_caches(os.environ["CCDT_CACHE_DIR"])
        _program_cache.enable(None)

    def example(name, values=None):
        s = cj.load_scenario(name, values or {})
        p = cj.build_params(s, cj.synthesize(s))
        return s, p, cj.build_initial_state(s, p)
""")


def _run(body: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HOOKED + textwrap.dedent(body)],
                          capture_output=True, text=True, timeout=timeout)


def _passes(body: str) -> str:
    done = _run(body)
    assert done.returncode == 0, done.stderr[-4000:]
    return done.stdout


@pytest.mark.slow
def test_the_single_run_field_meets_its_annotations():
    out = _passes("""
        for name in ("example1", "example2"):
            s, p, y = example(name, {"simulation.t_final": 1.0})
            for t in (0.05, 0.3, 0.9):          # under DoS and not
                cj.vector_field(jnp.asarray(t), y, p)
            result = cj.run(s)                   # the driver: error coordinates, diffrax
            assert result.status == "ok", result.status
        print("checked")
    """)
    assert "checked" in out


@pytest.mark.slow
def test_the_lane_field_meets_its_annotations_shared_gathered_and_per_run():
    out = _passes("""
        s, p, y = example("example2")
        B = 3
        keys = ("mu1", "mu2", "mu3", "omega", "dbar", "G", "dos_switch_times")
        stack = lambda a: jnp.stack([a * (1.0 + 0.1 * r) for r in range(B)])
        batch = eqx.tree_at(lambda q: tuple(getattr(q, k) for k in keys), p,
                            tuple(stack(getattr(p, k)) for k in keys))
        batch = eqx.tree_at(
            lambda q: tuple(g.attack_slope for g in q.groups)
            + tuple(g.attack_offset for g in q.groups), batch,
            tuple(stack(g.attack_slope) for g in p.groups)
            + tuple(stack(g.attack_offset) for g in p.groups))
        states = jax.tree_util.tree_map(lambda a: jnp.stack([a] * B), y)
        for configuration in ((0, 0, 0), (0, 1, 0), (0, 1, 2)):   # broadcast, gather, identity
            lp = lane_params(batch, np.array(configuration))
            yb = to_block_state(states, np.array(configuration))
            for t in (0.05, 0.3):
                lane_vector_field(jnp.asarray(t), yb, lp)
        # falsification's candidates: every run its own waveform (a trailing lane axis)
        waveform = ("attack_amplitude", "attack_frequency", "attack_phase",
                    "attack_knot_values")
        per_run = eqx.tree_at(
            lambda q: tuple(getattr(g, k) for g in q.groups for k in waveform), batch,
            tuple(stack(getattr(g, k)) for g in p.groups for k in waveform))
        lp = lane_params(per_run, np.arange(B))
        assert lp.groups[0].attack_amplitude.shape[-1] == B
        lane_vector_field(jnp.asarray(0.3), to_block_state(states, np.arange(B)), lp)
        spec = cj.SweepSpec(scenario="example2", grid={"mu2": (0.5, 1.0), "seed": (0, 1)},
                            overrides=("t_final=1.0",))
        import tempfile
        with tempfile.TemporaryDirectory() as out:
            result = cj.run_sweep(spec, out)
            assert result.dataset.sizes["run"] == 4
        print("checked")
    """)
    assert "checked" in out


def test_a_wrongly_shaped_leaf_is_caught():
    # The checks are live: a K of the wrong size fails at construction, naming the field.
    done = _run("""
        s, p, y = example("example2")
        import dataclasses
        group = p.groups[0]
        dataclasses.replace(group, K=group.K[:, :, :-1])   # K is (g, m, n): one column short
    """)
    assert done.returncode != 0
    assert "TypeCheckError" in done.stderr and "K" in done.stderr, done.stderr[-2000:]
