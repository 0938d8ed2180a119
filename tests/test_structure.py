"""The vector field is one pure, traceable function whose cost does not unroll per agent."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._simulate import step_size_controller

from helpers import random_scenario


def _subjaxprs(eqn):
    for param in eqn.params.values():
        for item in param if isinstance(param, tuple | list) else (param,):
            inner = getattr(item, "jaxpr", None)
            if inner is not None:
                yield getattr(inner, "jaxpr", inner)


def _primitives(jaxpr):
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub in _subjaxprs(eqn):
            names |= _primitives(sub)
    return names


def _count_eqns(jaxpr):
    return sum(1 + sum(_count_eqns(sub) for sub in _subjaxprs(eqn)) for eqn in jaxpr.eqns)


def _setup(scenario):
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    return params, cj.build_initial_state(scenario, params)


def _callbacks_by_path(jaxpr, path=()):
    """(enclosing primitives, callback name) for every host callback in a jaxpr."""
    found = []
    for eqn in jaxpr.eqns:
        if "callback" in eqn.primitive.name:
            found.append((path, eqn.primitive.name))
        for sub in _subjaxprs(eqn):
            found += _callbacks_by_path(sub, path + (eqn.primitive.name,))
    return found


def test_no_host_callbacks_in_the_vector_field_or_the_step_loop():
    scenario = cj.load_scenario("example1", ["t_final=1.0"])
    params, y0 = _setup(scenario)
    vf = jax.make_jaxpr(cj.vector_field)(0.3, y0, params).jaxpr
    assert _callbacks_by_path(vf) == []
    ts = jnp.linspace(0.0, 1.0, 11)
    whole = jax.make_jaxpr(lambda p, y: cj.solve(p, y, ts, max_steps=1000).ys)(params, y0).jaxpr
    assert "while" in _primitives(whole)
    # equinox's input checks on `ts` run once, before the loop; nothing runs per step.
    in_loop = [c for c in _callbacks_by_path(whole) if "while" in c[0]]
    assert in_loop == []


def _same_shape_scenario(n_followers):
    return random_scenario(3, n_followers=n_followers, sizes=(3,), p=2, q=2)


def test_vector_field_size_is_flat_in_the_number_of_followers():
    counts = []
    # Groups of one member trace a few extra size-1 reshapes, so start at two per group.
    for n in (4, 8, 32):
        scenario = _same_shape_scenario(n)
        params, y0 = _setup(scenario)
        assert len(params.groups) == 2  # two input sizes (m = p and m = p + 1), any N
        counts.append(_count_eqns(jax.make_jaxpr(cj.vector_field)(0.3, y0, params).jaxpr))
    assert counts[0] == counts[1] == counts[2], counts


def test_gains_slopes_and_states_are_traced_leaves_no_recompile():
    scenario = cj.load_scenario("example2")
    params, y0 = _setup(scenario)
    traces = []

    @jax.jit
    def rate(params, y0):
        traces.append(1)
        return cj.vector_field(0.5, y0, params).state_estimate

    rate(params, y0)
    changed = eqx.tree_at(lambda p: (p.mu1, p.mu2, p.mu3, p.omega), params,
                          (jnp.asarray(3.0), jnp.asarray(2.0), jnp.asarray(9.0),
                           jnp.asarray(0.05)))
    changed = eqx.tree_at(lambda p: p.groups[0].attack_slope, changed,
                          2 * params.groups[0].attack_slope)
    y1 = eqx.tree_at(lambda s: s.state_estimate, y0, y0.state_estimate + 1.0)
    rate(changed, y1)
    assert len(traces) == 1


def test_vmap_and_grad_over_the_gains():
    scenario = cj.load_scenario("example1")
    params, y0 = _setup(scenario)

    def dzeta(mu2):
        p = eqx.tree_at(lambda p: p.mu2, params, mu2)
        return jnp.sum(cj.vector_field(0.1, y0, p).state_estimate)

    batch = jax.vmap(dzeta)(jnp.array([0.5, 1.0, 2.0]))
    assert batch.shape == (3,) and np.all(np.isfinite(batch))
    # d(dζ/dt)/dμ2 is linear in μ2 at t = 0.1 (no DoS): the finite difference is exact.
    g = jax.grad(dzeta)(jnp.asarray(0.7))
    np.testing.assert_allclose(g, (dzeta(1.7) - dzeta(0.7)), rtol=1e-10)


def test_dos_switch_times_are_declared_to_the_solver():
    scenario = cj.load_scenario("example2")
    params, _ = _setup(scenario)
    controller = step_size_controller(params, 1e-8, 1e-8)
    np.testing.assert_array_equal(np.asarray(controller.jump_ts),
                                  scenario.dos.switch_times(30.0))
    no_dos = cj.load_scenario("example2", ["dos.periodic.duration=0.0"])
    params, _ = _setup(no_dos)
    assert step_size_controller(params, 1e-8, 1e-8).jump_ts is None


def test_dos_mask_is_half_open():
    switches = jnp.array([0.5, 1.53, 2.5, 3.53, jnp.inf, jnp.inf])
    ts = jnp.array([0.0, 0.5, 1.0, 1.53, 2.0, 2.5, 3.6, 100.0])
    np.testing.assert_array_equal(jax.vmap(lambda t: cj.under_attack(t, switches))(ts),
                                  [0, 1, 1, 0, 0, 1, 0, 0])


def test_repeated_runs_of_one_shape_reuse_the_compiled_solve():
    scenario = cj.load_scenario("example1", ["t_final=2.0"])
    first = cj.run(scenario, seed=1)
    again = cj.run(cj.load_scenario("example1", ["t_final=2.0", "mu1=3.0", "rtol=1e-6"]),
                   seed=2)
    assert again.solver_stats["compile_s"] == 0.0
    # ...and the new gains and tolerance did take effect.
    assert again.solver_stats["num_steps"] != first.solver_stats["num_steps"]


def test_the_cache_of_compiled_solves_is_bounded(monkeypatch):
    # Each compiled program holds memory mappings (a process has vm.max_map_count).
    from ccdt_jax import _program_cache

    # A run uses four programs: its block of one lane built, its solve, its observations
    # with their metrics (one for both layers), and its final state read back.
    monkeypatch.setattr(_program_cache, "_COMPILED_KEEP", 4)
    scenario = cj.load_scenario("example1", ["t_final=0.5"])
    cj.run(scenario, layer="twin")
    cj.run(scenario, layer="single")  # CPL attacks: three other programs, the same measure
    assert len(_program_cache._COMPILED) == 4
    assert cj.run(scenario, layer="single").solver_stats["compile_s"] == 0.0


def test_the_public_map_names_every_user_facing_entry_point():
    import ccdt_jax as cj

    for name in ("run_sweep", "SweepSpec", "load_sweep_spec", "SweepResult", "to_grid",
                 "scenario_for_run", "run_sweep_dask", "TuneSpec", "tune", "TuneResult",
                 "load_tune_spec", "compare", "CompareResult", "prepare_sweep", "plot_run"):
        assert hasattr(cj, name), name


def test_the_readme_and_the_docs_use_public_names_only():
    import re
    from pathlib import Path

    import ccdt_jax as cj

    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
    text = "\n".join(page.read_text() for page in pages)
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))
    assert "cj.run(" in code  # the pages were read
    assert "ccdt_jax._" not in code and "from ccdt_jax." not in code
    for name in set(re.findall(r"\bcj\.([A-Za-z_]\w*)", code)):
        assert hasattr(cj, name), name


def test_no_package_imports_another_packages_private_modules():
    # Sub-packages meet through their __init__s: nothing reaches into another package's
    # private modules or takes its private names.
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "ccdt_jax"
    inside = re.compile(r"from \.\.(_\w+)\.(_\w+) import|from \.\.\w* import .*\b_[a-z]\w*")
    top = re.compile(r"from \.(_\w+)\.(_\w+) import|from \._\w+ import .*\b_[a-z]\w*")
    offenders = []
    for path in root.rglob("*.py"):
        pattern = top if path.parent == root else inside
        for line in path.read_text().splitlines():
            if pattern.search(line):
                offenders.append(f"{path.relative_to(root)}: {line.strip()}")
    assert not offenders, offenders


def test_one_status_vocabulary_for_runs_sweeps_and_stores():
    import ccdt_jax as cj
    from ccdt_jax._batch._engine import DIVERGED, MAX_STEPS, OK, SOLVER_FAILED, TOO_STIFF

    assert [cj.Status.from_code(c) for c in (OK, MAX_STEPS, DIVERGED, SOLVER_FAILED,
                                             TOO_STIFF)] == [
        cj.Status.OK, cj.Status.MAX_STEPS_REACHED, cj.Status.DIVERGED,
        cj.Status.SOLVER_FAILED, cj.Status.TOO_STIFF]
    for status in cj.Status:
        assert status == status.value and status.description
        assert cj.Status.from_code(status.code) is status


def test_a_python_caller_writes_the_same_run_directory_as_the_cli(tmp_path, capsys):
    import json

    import ccdt_jax as cj
    from ccdt_jax._cli import main

    scenario = cj.load_scenario("example1", ["t_final=1.0"])
    summary = cj.run(scenario).save(tmp_path / "py", figures=False)
    assert main(["run", "example1", "--set", "t_final=1.0", "--out", str(tmp_path / "cli"),
                 "--json", "--no-figures"]) == 0
    cli = json.loads(capsys.readouterr().out)
    for name in ("scenario.toml", "trajectories.nc", "summary.json"):
        assert (tmp_path / "py" / name).exists() and (tmp_path / "cli" / name).exists()
    assert summary["measured_ultimate_bound"] == cli["measured_ultimate_bound"]
    assert ((tmp_path / "py" / "scenario.toml").read_text()
            == (tmp_path / "cli" / "scenario.toml").read_text())


def test_no_tracked_file_outside_docs_is_a_binary_over_1_mb():
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    large = []
    for name in filter(None, listed.stdout.decode().split("\0")):
        path = root / name
        if name.startswith("docs/") or not path.is_file() or path.stat().st_size <= 1 << 20:
            continue
        with path.open("rb") as handle:
            if b"\0" in handle.read(8192):
                large.append(f"{name} ({path.stat().st_size / 2**20:.1f} MiB)")
    assert not large, f"binaries over 1 MB tracked outside docs/: {large}"


def _package_imports() -> dict[str, set[str]]:
    """Every module of ccdt_jax (dotted name) and the package modules it imports relatively,
    at any depth: function-level (lazy) imports and TYPE_CHECKING blocks included."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = {}
    for path in (root / "ccdt_jax").rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.ImportFrom) and node.level):
                continue
            base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
            names = [f"{target}.{a.name}" for a in node.names]
            graph[name] |= {t for t in [target, *names] if t in files
                            and files[t].name != "__init__.py"}
    return graph


def test_no_module_imports_a_module_that_imports_it_back():
    """Issue 33, item 4: no circle in the package's modules, lazy and TYPE_CHECKING imports
    included (a package's __init__, which only re-exports, is not a module here)."""
    graph = _package_imports()
    assert graph["ccdt_jax._batch._sequential"], "the import graph was not read"
    state: dict[str, int] = {}

    def visit(module, path):
        state[module] = 1
        for other in sorted(graph[module]):
            assert state.get(other) != 1, " -> ".join(path + [other])
            if other not in state:
                visit(other, path + [other])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not graph["ccdt_jax._errors"], graph["ccdt_jax._errors"]  # the bottom names none
