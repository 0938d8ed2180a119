"""Hypothesis fuzzing of the scenario, sweep and tuning parsers: a clear error or success,
never a crash."""

import copy

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import ccdt_jax as cj
from ccdt_jax import scenario_from_dict
from ccdt_jax._batch._spec import spec_from_dict
from ccdt_jax._scenario._toml import load_scenario_dict
from ccdt_jax._tune._spec import spec_from_dict as tune_spec_from_dict

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=12)

BASE = load_scenario_dict("example1")


def _paths(tree, prefix=()):
    """Every path into a nested dict/list scenario table."""
    yield prefix
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from _paths(value, prefix + (i,))


PATHS = [p for p in _paths(BASE) if p]
KNOWN_KEYS = sorted({str(p[-1]) for p in PATHS if isinstance(p[-1], str)}
                    | {"kind", "amplitude", "frequency", "random", "edges", "fdi", "camouflage",
                       "sender", "receiver", "targets", "times", "values"})


def _mutate(data, path, value):
    node = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value


def _accepts_or_clear_error(build, data):
    try:
        build(data)
    except cj.ScenarioError as exc:
        assert str(exc)  # a message a person can read
    except Warning:
        pass


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(PATHS), values), min_size=1, max_size=3))
def test_mutated_scenarios_load_or_fail_clearly(mutations):
    data = copy.deepcopy(BASE)
    for path, value in mutations:
        try:
            _mutate(data, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed this path
    _accepts_or_clear_error(scenario_from_dict, data)


@SETTINGS
@given(st.dictionaries(st.sampled_from(KNOWN_KEYS + ["bogus"]), values, max_size=4),
       st.sampled_from(["top", "gains", "dos", "simulation", "initial", "attack"]))
def test_random_tables_in_a_scenario_fail_clearly(table, where):
    data = copy.deepcopy(BASE)
    if where == "top":
        data.update(table)
    elif where == "attack":
        data["followers"][0]["attack"] = table
    else:
        data[where] = table
    _accepts_or_clear_error(scenario_from_dict, data)


@SETTINGS
@given(st.text(max_size=40))
def test_set_overrides_fail_clearly(item):
    _accepts_or_clear_error(lambda s: cj.load_scenario("example1", [s]), item)


axis_names = st.sampled_from(["mu1", "mu2", "mu3", "omega", "seed", "attack_scale",
                              "dos_period", "dos_duration", "dos_start", "mu4",
                              "followers.0.attack.slope", "fdi.0.bias", "dos.random.seed",
                              # CPL axes (they need the single layer) and malformed ones
                              "fdi.*.slope", "camouflage.0.weights", "fdi.x.slope",
                              # aliases of the named axes: naming one field twice is an error
                              "gains.mu1", "gains.omega", "initial.seed",
                              "dos.periodic.period"])
axis_specs = st.one_of(st.lists(scalars, max_size=4),
                       st.dictionaries(st.sampled_from(["values", "linspace", "logspace",
                                                        "count", "start", "step"]),
                                       values, max_size=2), scalars)


@SETTINGS
@given(st.dictionaries(axis_names, axis_specs, max_size=3),
       st.dictionaries(st.sampled_from(["block_size", "chunk_size", "max_runs",
                                        "save_trajectories", "workers", "share_twin_layer"]),
                       st.one_of(values, st.integers(-3, 3)), max_size=2),
       st.dictionaries(st.sampled_from(["runs", "seed", "mu1", "omega"]), values, max_size=2),
       st.one_of(st.just("example1"), scalars),
       st.one_of(st.none(), st.sampled_from(["twin", "single", ["twin", "single"],
                                             ["single", "single"], "double", 3, []])),
       st.one_of(st.none(), st.sampled_from(["fdi", "composite", "none", "fdii", 1])))
def test_sweep_specs_parse_or_fail_clearly(axes, engine, random, scenario, layer, attack):
    data = {"scenario": scenario, "axes": axes, "engine": engine, "random": random}
    if layer is not None:
        data["layer"] = layer
    if attack is not None:
        data["attack"] = attack

    def build(d):
        spec = spec_from_dict(d)
        spec.run_table() if spec.n_runs <= 10_000 else None

    _accepts_or_clear_error(build, data)


@SETTINGS
@given(st.dictionaries(st.sampled_from(["batch_size", "steps", "heldout_seeds", "train_seed",
                                        "attack_scale", "rtol", "sharpness", "checkpoints",
                                        "effort_weight", "bogus"]), values, max_size=3),
       st.dictionaries(st.sampled_from(["name", "learning_rate", "schedule", "b1"]), values,
                       max_size=2))
def test_tuning_specs_parse_or_fail_clearly(tune, optimizer):
    def build(d):
        spec = tune_spec_from_dict(d)
        from ccdt_jax._tune._tuner import make_optimizer

        make_optimizer(spec)

    _accepts_or_clear_error(build, {"scenario": "example1", "tune": tune, "optimizer": optimizer})


def test_the_fuzzers_reach_valid_inputs_too():
    # Not only errors: the unmutated tables are accepted.
    scenario_from_dict(copy.deepcopy(BASE))
    spec_from_dict({"scenario": "example1", "axes": {"mu1": [1.0, 2.0]}})
    with pytest.raises(cj.ScenarioError, match="unknown sweep axis 'mu4'"):
        spec_from_dict({"scenario": "example1", "axes": {"mu4": [1.0]}})
    with pytest.raises(cj.ScenarioError, match="name the same field"):
        spec_from_dict({"scenario": "example1", "axes": {"mu1": [1.0], "gains.mu1": [2.0]}})


simulation_keys = st.sampled_from(["t_final", "dt_output", "rtol", "max_steps", "tail_fraction"])
positive_numbers = st.one_of(st.floats(1e-15, 1e6), st.integers(-2, 10**7), scalars)


@SETTINGS
@given(st.dictionaries(simulation_keys, positive_numbers, min_size=1, max_size=3))
def test_simulation_settings_are_accepted_or_refused_before_any_allocation(settings_):
    # dt_output = 1e-12 once tried to allocate 14.6 TiB of saved times: now every accepted
    # setting has a bounded output grid.
    data = copy.deepcopy(BASE)
    data.setdefault("simulation", {}).update(settings_)

    def build(d):
        scenario = scenario_from_dict(d)
        assert scenario.simulation.output_times.size <= 200_001

    _accepts_or_clear_error(build, data)


# Issue 21: what found the defects of the newest features -- path spellings (leading
# zeros, `*`, spaces), integers at the int64 and uint64 edges, booleans, huge counts.
edge_integers = st.sampled_from([0, 1, 2**31 - 1, 2**53 - 1, 2**53, 2**63 - 1, 2**63,
                                 2**64 - 1, 2**64, -1, -(2**63), 10**11])
spelled_paths = st.builds(
    lambda table, index, field, pad: f"{table}.{index if index == '*' else index.zfill(pad)}"
                                     f".{field}{' ' if pad == 3 else ''}",
    st.sampled_from(["fdi", "camouflage", "followers"]),
    st.sampled_from(["*", "0", "1", "7"]),
    st.sampled_from(["slope", "bias", "weights", "attack.slope"]),
    st.integers(1, 3))
edge_specs = st.one_of(
    st.lists(st.one_of(edge_integers, st.booleans(), st.floats(allow_nan=True)), max_size=3),
    st.fixed_dictionaries({"count": st.one_of(edge_integers, st.booleans(),
                                              st.floats(-1, 1e12))},
                          optional={"start": edge_integers}),
    st.fixed_dictionaries({"linspace": st.tuples(st.floats(-1e308, 1e308),
                                                 st.floats(-1e308, 1e308),
                                                 st.one_of(edge_integers, st.floats(0, 10)))
                           .map(list)}),
    st.fixed_dictionaries({"logspace": st.tuples(st.floats(1e-300, 1e300),
                                                 st.floats(1e-300, 1e300), edge_integers)
                           .map(list)}))


@SETTINGS
@given(st.dictionaries(st.one_of(spelled_paths, st.sampled_from(["seed", "mu1", "mu2"])),
                       edge_specs, min_size=1, max_size=3),
       st.sampled_from(["twin", "single"]))
def test_edge_spellings_and_sizes_give_a_bounded_grid_or_a_clear_error(axes, layer):
    """Every accepted spec gives a bounded grid whose axis names are canonical and
    distinct, and a run table that holds exactly its seeds."""
    data = {"scenario": "example1", "axes": axes, "layer": layer, "attack": "fdi"}

    def build(d):
        spec = spec_from_dict(d)
        for name, values in spec.grid.items():
            assert len(values) <= 1_000_000, name
            assert name == name.strip()
            assert all(p == str(int(p)) for p in name.split(".") if p.isdigit()), name
        if spec.n_runs <= 10_000:
            table = spec.run_table()
            if "seed" in spec.grid:
                assert set(table["seed"].tolist()) <= {int(v) for v in spec.grid["seed"]}

    _accepts_or_clear_error(build, data)
