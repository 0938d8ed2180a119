"""Scenario files: TOML in and out, strict about keys, and `--set` overrides."""

from __future__ import annotations

import copy
import dataclasses
import difflib
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._errors import MALFORMED_INPUT, ScenarioError
from ._actuation import ATTACK_KINDS, AbstractActuationAttack, ActuationAttack
from ._cpl_attacks import CamouflageAttacker, FDIAttack
from ._dos import (
    DoSSchedule,
    PeriodicDoS,
    RandomDoS,
)
from ._model import (
    Follower,
    Gains,
    Graph,
    InitialConditions,
    Leaders,
    Scenario,
    SimulationSettings,
)
from ._toml_writer import dumps as toml_text


def _keys(cls) -> set[str]:
    """The keys of a scenario table: the fields of the dataclass it builds."""
    return {f.name for f in dataclasses.fields(cls)}


_TOP_KEYS = _keys(Scenario)
_FDI_KEYS = _keys(FDIAttack)
_CAMOUFLAGE_KEYS = _keys(CamouflageAttacker)
_LEADER_KEYS = _keys(Leaders)
_FOLLOWER_KEYS = _keys(Follower)
#: An attack table: its kind, the ramp, and the fields any kind takes.
_ATTACK_KEYS = {"kind", "slope", "offset"}.union(
    *(cls.fields for cls in ATTACK_KINDS.values()))
_GRAPH_KEYS = _keys(Graph)
_DOS_KEYS = _keys(DoSSchedule)
_RANDOM_DOS_KEYS = _keys(RandomDoS)
_PERIODIC_KEYS = _keys(PeriodicDoS)
_GAIN_KEYS = _keys(Gains)
_INITIAL_KEYS = _keys(InitialConditions)
_SIMULATION_KEYS = _keys(SimulationSettings)

# Bare names accepted by `--set`, resolved to their dotted path.
_SHORTHANDS = {
    **{key: ("gains", key) for key in _GAIN_KEYS},
    **{key: ("simulation", key) for key in _SIMULATION_KEYS},
    **{key: ("initial", key) for key in _INITIAL_KEYS},
    **{key: ("dos", "periodic", key) for key in _PERIODIC_KEYS},
}

BUILTIN_SCENARIOS = ("example1", "example2")
"""The names of the scenarios shipped with the package (``_scenario/examples/``): the
paper's Example 1 and Example 2 (Section V), accepted wherever a scenario file is."""


def check_keys(table: Any, allowed: set[str], where: str, required: tuple[str, ...] = ()):
    """`table` is a table whose keys are among `allowed` (an unknown key is named, with
    the closest known one) and include `required`; `where` names it in the messages."""
    if not isinstance(table, dict):
        raise ScenarioError(f"[{where}] must be a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            hint = difflib.get_close_matches(key, sorted(allowed), n=1)
            suggestion = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise ScenarioError(
                f"unknown key '{key}' in [{where}]{suggestion}; known keys: "
                + ", ".join(sorted(allowed))
            )
    for key in required:
        if key not in table:
            raise ScenarioError(f"missing required key '{key}' in [{where}]")


def scenario_from_dict(data: dict) -> Scenario:
    """Build a [`Scenario`][ccdt_jax.Scenario] from the parsed TOML tables, rejecting unknown keys.

    Every malformed input is a [`ScenarioError`][ccdt_jax.ScenarioError] that names its table: a
    value of the wrong type that no specific check caught is reported with the table it was in.

    Args:
        data: the tables, as `tomllib.loads` gives them (or
            `scenario_to_dict`): ``leaders``, ``followers``, ``graph`` and
            ``gains`` are required; ``dos``, ``initial``, ``simulation``, ``fdi``,
            ``camouflage``, ``name`` and ``description`` are optional.

    Returns:
        The validated scenario (its assumptions are not checked here).

    Raises:
        ScenarioError: a key is unknown or missing, or a value is malformed.
    """
    where = ["top level"]
    try:
        return _scenario_from_dict(data, where)
    except ScenarioError:
        raise  # already names what is wrong (a ScenarioError is a ValueError too)
    except MALFORMED_INPUT as exc:
        raise ScenarioError(f"malformed value in [{where[0]}]: {type(exc).__name__}: "
                            f"{exc}") from None


def _scenario_from_dict(data: dict, where_now: list) -> Scenario:
    check_keys(data, _TOP_KEYS, "top level", ("leaders", "followers", "graph", "gains"))
    where_now[0] = "leaders"
    leaders = data["leaders"]
    check_keys(leaders, _LEADER_KEYS, "leaders", ("S", "R", "initial_states"))
    followers_data = data["followers"]
    if not isinstance(followers_data, list):
        raise ScenarioError("[[followers]] must be an array of tables")
    followers = []
    for i, fdata in enumerate(followers_data):
        where = f"followers.{i}"
        where_now[0] = where
        check_keys(fdata, _FOLLOWER_KEYS, where, ("A", "B", "C"))
        attack = None
        if "attack" in fdata:
            adata = fdata["attack"]
            check_keys(adata, _ATTACK_KEYS, f"{where}.attack")
            try:
                attack = ActuationAttack(**adata)
            except ScenarioError as exc:
                raise ScenarioError(f"[{where}.attack] {exc}") from None
        followers.append(
            Follower(
                A=fdata["A"], B=fdata["B"], C=fdata["C"], attack=attack,
                Q=fdata.get("Q"), R=fdata.get("R"), K=fdata.get("K"),
                initial_state=fdata.get("initial_state"),
                initial_estimate=fdata.get("initial_estimate"),
                name=str(fdata.get("name", "")),
            )
        )
    where_now[0] = "graph"
    graph = data["graph"]
    check_keys(graph, _GRAPH_KEYS, "graph", ("adjacency", "pinning"))
    where_now[0] = "dos"
    dos = data.get("dos", {})
    check_keys(dos, _DOS_KEYS, "dos")
    periodic = None
    if "periodic" in dos:
        pdata = dos["periodic"]
        check_keys(pdata, _PERIODIC_KEYS, "dos.periodic", ("period", "duration"))
        periodic = PeriodicDoS(pdata.get("start", 0.0), pdata["period"], pdata["duration"])
    intervals = dos.get("intervals", [])
    if not isinstance(intervals, list):
        raise ScenarioError("dos.intervals must be a list of [start, end] pairs")
    random_dos = None
    if "random" in dos:
        rdata = dos["random"]
        check_keys(rdata, _RANDOM_DOS_KEYS, "dos.random", ("rate", "mean_duration"))
        random_dos = RandomDoS(**rdata)
    edges = dos.get("edges", [])
    if not isinstance(edges, list):
        raise ScenarioError("dos.edges must be a list of [sender, receiver] pairs")
    where_now[0] = "gains"
    gains = data["gains"]
    check_keys(gains, _GAIN_KEYS, "gains", ("mu1", "mu2", "mu3"))
    initial = data.get("initial", {})
    check_keys(initial, _INITIAL_KEYS, "initial")
    simulation = data.get("simulation", {})
    check_keys(simulation, _SIMULATION_KEYS, "simulation")
    fdi, camouflage = [], []
    where_now[0] = "fdi / camouflage"
    for key, keys, required, cls, out in (
        ("fdi", _FDI_KEYS, ("sender", "receiver"), FDIAttack, fdi),
        ("camouflage", _CAMOUFLAGE_KEYS, ("name", "targets", "initial_state"),
         CamouflageAttacker, camouflage),
    ):
        tables = data.get(key, [])
        if not isinstance(tables, list):
            raise ScenarioError(f"[[{key}]] must be an array of tables")
        for k, table in enumerate(tables):
            check_keys(table, keys, f"{key}.{k}", required)
            table = dict(table)
            if "targets" in table:
                if isinstance(table["targets"], str):
                    raise ScenarioError(f"[{key}.{k}] targets must be a list of follower names")
                table["targets"] = tuple(table["targets"])
            out.append(cls(**table))
    names = leaders.get("names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ScenarioError("leaders.names must be a list of strings")
    where_now[0] = "the scenario as a whole"
    return Scenario(
        leaders=Leaders(leaders["S"], leaders["R"], leaders["initial_states"], tuple(names)),
        followers=tuple(followers),
        graph=Graph(graph["adjacency"], graph["pinning"]),
        dos=DoSSchedule(periodic, tuple(tuple(iv) if isinstance(iv, list) else iv
                                        for iv in intervals), random_dos,
                        tuple(tuple(e) if isinstance(e, list) else e for e in edges)),
        gains=Gains(**gains),
        initial=InitialConditions(**initial),
        simulation=SimulationSettings(**simulation),
        name=str(data.get("name", "scenario")),
        description=str(data.get("description", "")),
        fdi=tuple(fdi),
        camouflage=tuple(camouflage),
    )


def _listify(array: ArrayLike) -> list:
    return np.asarray(array, dtype=np.float64).tolist()


def _attack_dict(attack: AbstractActuationAttack) -> dict:
    out: dict[str, Any] = {"kind": attack.kind, "slope": _listify(attack.slope),
                           "offset": _listify(attack.offset)}
    for name in attack.fields:
        value = getattr(attack, name)
        out[name] = value if isinstance(value, int | float) else _listify(value)
    return out


def _number_or_list(value):
    return float(value) if np.ndim(value) == 0 else _listify(value)


def gain_table(gains: Gains) -> dict[str, Any]:
    """The ``[gains]`` table: every field of `Gains`, the plain numbers first and then,
    where set, the optional ones (``dbar``, ``G``), in field order (so that a new gain
    is written without a line here)."""
    fields = dataclasses.fields(gains)
    optional = [f for f in fields if f.default is None]
    table: dict[str, Any] = {}
    for f in [f for f in fields if f not in optional] + optional:
        value = getattr(gains, f.name)
        if value is not None:
            table[f.name] = _listify(value) if isinstance(value, np.ndarray) else value
    return table


def scenario_to_dict(scenario: Scenario) -> dict:
    """The TOML tables of a scenario; [`scenario_from_dict`][ccdt_jax.scenario_from_dict] inverts it
    exactly.

    Args:
        scenario: the scenario to write.

    Returns:
        The tables as plain Python values (lists, floats, strings), every default
            filled in; ready for ``tomli_w`` or JSON.
    """
    out: dict[str, Any] = {"name": scenario.name}
    if scenario.description:
        out["description"] = scenario.description
    L = scenario.leaders
    out["leaders"] = {"S": _listify(L.S), "R": _listify(L.R),
                      "initial_states": _listify(L.initial_states), "names": list(L.names)}
    followers = []
    for f in scenario.followers:
        fd: dict[str, Any] = {"name": f.name, "A": _listify(f.A), "B": _listify(f.B),
                              "C": _listify(f.C), "attack": _attack_dict(f.actuation_attack)}
        for key in ("Q", "R", "K", "initial_state", "initial_estimate"):
            value = getattr(f, key)
            if value is not None:
                fd[key] = _listify(value)
        followers.append(fd)
    out["followers"] = followers
    out["graph"] = {"adjacency": _listify(scenario.graph.adjacency),
                    "pinning": _listify(scenario.graph.pinning)}
    dos: dict[str, Any] = {}
    if scenario.dos.periodic is not None:
        p = scenario.dos.periodic
        dos["periodic"] = {"start": p.start, "period": p.period, "duration": p.duration}
    if scenario.dos.intervals:
        dos["intervals"] = [list(iv) for iv in scenario.dos.intervals]
    if scenario.dos.random is not None:
        r = scenario.dos.random
        dos["random"] = {"rate": r.rate, "mean_duration": r.mean_duration, "seed": r.seed,
                         "start": r.start}
    if scenario.dos.edges:
        dos["edges"] = [list(e) for e in scenario.dos.edges]
    out["dos"] = dos
    out["gains"] = gain_table(scenario.gains)
    i = scenario.initial
    out["initial"] = {"seed": i.seed, "distribution": i.distribution, "low": float(i.low),
                      "high": float(i.high), "scale": float(i.scale)}
    s = scenario.simulation
    out["simulation"] = {"t_final": s.t_final, "dt_output": s.dt_output, "rtol": s.rtol,
                         "atol": s.atol, "max_steps": s.max_steps,
                         "tail_fraction": s.tail_fraction,
                         "settling_tolerance": s.settling_tolerance,
                         "coordinates": s.coordinates,
                         "verify_rtol_factor": s.verify_rtol_factor,
                         "verify_tolerance": s.verify_tolerance, "solver": s.solver}
    if s.tail is not None:
        out["simulation"]["tail"] = s.tail
    # Written only when they are not the defaults, so that the fingerprints of the sweeps
    # that never set them stay what they were.
    defaults = type(s).__dataclass_fields__
    for key in ("until", "max_t_final", "steady_tolerance"):
        if getattr(s, key) != defaults[key].default:
            out["simulation"][key] = getattr(s, key)
    if scenario.fdi:
        out["fdi"] = [{"sender": a.sender, "receiver": a.receiver,
                       "bias": _number_or_list(a.bias),
                       "slope": _number_or_list(a.slope)} for a in scenario.fdi]
    if scenario.camouflage:
        out["camouflage"] = [
            {"name": a.name, "targets": list(a.targets),
             "initial_state": _listify(a.initial_state),
             "weights": _number_or_list(a.weights),
             **({} if a.S is None else {"S": _listify(a.S)})}
            for a in scenario.camouflage]
    return out


def scenario_to_toml(scenario: Scenario) -> str:
    """Serialize a scenario to TOML text that [`load_scenario`][ccdt_jax.load_scenario] reads back.

    Args:
        scenario: the scenario to write.

    Returns:
        The TOML text of `scenario_to_dict`'s tables, each matrix a list of rows, one
        row per line (`ccdt_jax._scenario._toml_writer`); it reads back exactly.
    """
    return toml_text(scenario_to_dict(scenario))


def _read_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where} is not valid TOML: {exc}") from None


def read_toml_file(path: str | Path, what: str = "file") -> dict:
    """The tables of a TOML file, or a [`ScenarioError`][ccdt_jax.ScenarioError] that says what is
    wrong with it: missing, a directory, unreadable, not text, or not TOML. `what` names the
    kind of file in the messages ("scenario", "sweep spec", ...)."""
    path = Path(path)
    if not path.exists():
        raise ScenarioError(f"no {what} file {str(path)!r}")
    if path.is_dir():
        raise ScenarioError(f"{path} is a directory, not a {what} TOML file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(f"{path} is not a {what} TOML file: it is not UTF-8 text") from None
    except OSError as exc:
        raise ScenarioError(f"cannot read the {what} file {path}: {exc.strerror or exc}") from None
    if "\x00" in text:
        raise ScenarioError(f"{path} is not a {what} TOML file: it is binary")
    return _read_toml(text, str(path))


def _builtin_text(name: str) -> str:
    return resources.files("ccdt_jax._scenario").joinpath("examples", f"{name}.toml").read_text()


def load_scenario_dict(source: str | Path) -> dict:
    """The raw tables of a built-in scenario name or a TOML file path."""
    text = str(source)
    if text in BUILTIN_SCENARIOS:
        return _read_toml(_builtin_text(text), f"built-in scenario {text}")
    path = Path(text)
    if not path.exists():
        raise ScenarioError(
            f"no scenario named {text!r}: not a built-in ({', '.join(BUILTIN_SCENARIOS)}) "
            "and no such file"
        )
    return read_toml_file(path, "scenario")


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        return raw


def override_path(key: str) -> tuple[str, ...]:
    """The path of an override key, parsed once: a dotted path (``gains.mu1``,
    ``followers.0.attack.slope``, ``fdi.*.slope``) or the bare name of a gain,
    simulation, initial or periodic-DoS setting (``mu1``, ``t_final``, ``seed``)."""
    if not isinstance(key, str) or not key:
        raise ScenarioError(f"an override key is a dotted path such as gains.mu1, got {key!r}")
    if "." in key:
        return tuple(key.split("."))
    if key in _SHORTHANDS:
        return _SHORTHANDS[key]
    if key in ("name", "description", "fdi", "camouflage"):
        return (key,)
    hint = difflib.get_close_matches(key, sorted(_SHORTHANDS), n=1)
    suggestion = f" (did you mean '{hint[0]}'?)" if hint else ""
    raise ScenarioError(
        f"--set: unknown key '{key}'{suggestion}; use a dotted path such as "
        "gains.mu1 or one of: " + ", ".join(sorted(_SHORTHANDS))
    )


def parse_overrides(overrides) -> dict[str, Any]:
    """``key=value`` strings (``--set``, a spec's ``set``) as ``{key: value}``, each value
    a TOML literal (``3.5``, ``[[1, 0], [0, 1]]``; a bare word stays a string)."""
    values: dict[str, Any] = {}
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ScenarioError(f"--set expects key=value, got {item!r}")
        key, raw = (part.strip() for part in item.split("=", 1))
        override_path(key)  # an unknown key is an error before any value is parsed
        values.pop(key, None)  # a later override of one key wins, and comes last
        values[key] = _parse_value(raw)
    return values


def _plain(value):
    """A value as the scenario tables hold it: numpy arrays and scalars as lists and
    Python numbers."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def apply_overrides(data: dict, overrides) -> dict:
    """Apply overrides to raw scenario tables and return a new dict.

    `overrides` is a mapping ``{key: value}`` of Python values (numbers, lists, numpy
    arrays), or ``key=value`` strings as ``--set`` takes them (`parse_overrides`).
    Keys are `override_path` keys. An index ``*`` means every entry of a list
    (``fdi.*.slope`` sets the slope of every FDI attack); the value ``"default"``
    removes the key so its default applies.

    Args:
        data: the raw scenario tables (as read from TOML); not modified.
        overrides (dict | Iterable[str]): a mapping ``{key: value}`` or an iterable of
            ``key=value`` strings; for one key given twice as strings, the later wins.

    Returns:
        A deep copy of `data` with the overrides applied (not validated; see
            `scenario_from_dict`).

    Raises:
        ScenarioError: a key is unknown or its path does not fit the tables (an index
            out of range, ``*`` on a table, a whole list entry replaced), or a string
            is not ``key=value``.
    """
    if not isinstance(overrides, dict):
        overrides = parse_overrides(list(overrides))
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        _set_path(data, override_path(key), _plain(value), key)
    return data


def _set_path(node: Any, path: tuple[str, ...], value: Any, key: str, depth: int = 0) -> None:
    """Set `path` below `node` to `value` (``*`` descends into every list entry)."""
    if depth == len(path) - 1:
        if isinstance(node, list):
            raise ScenarioError(f"--set {key}: cannot replace a whole list entry")
        if value == "default":
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
        return
    part = path[depth]
    if isinstance(node, list):
        if part == "*":
            if not node:
                raise ScenarioError(f"--set {key}: '{'.'.join(path[:depth])}' is empty")
            children = node
        else:
            # 0 .. len-1 only: a negative index (-1, the last) is refused, as sweeps do
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(
                    f"--set {key}: '{part}' is not an index into a list of {len(node)} "
                    f"(0 to {len(node) - 1})")
            children = [node[int(part)]]
    else:
        if part == "*" and part not in node:
            raise ScenarioError(f"--set {key}: '{'.'.join(path[:depth]) or key}' is not a "
                                "list, so '*' has nothing to range over")
        children = [node.setdefault(part, {})]
    for child in children:
        if not isinstance(child, dict | list):
            raise ScenarioError(f"--set {key}: '{'.'.join(path[: depth + 1])}' is not a table")
        _set_path(child, path, value, key, depth + 1)


def override_scenario(scenario: Scenario, overrides) -> Scenario:
    """`scenario` with overrides applied: ``{key: value}`` (values, as sweeps pass them;
    no value goes through text) or ``key=value`` strings. They are applied to its tables
    and the tables validated as a loaded scenario's are.

    Args:
        scenario: the scenario to change; it is not modified.
        overrides (dict | Iterable[str] | None): ``{key: value}`` or ``key=value``
            strings, keyed as in `apply_overrides`; None: none.

    Returns:
        A new, validated scenario.

    Raises:
        TypeError: `overrides` is neither a mapping nor an iterable of strings.
        ScenarioError: an override is invalid, or the changed tables are not a valid
            scenario.
    """
    if overrides is None:
        overrides = {}
    elif not isinstance(overrides, dict):
        # a list once (a generator is read here, not consumed by the check)
        try:
            items = None if isinstance(overrides, str) else list(overrides)
        except TypeError:
            items = None
        if items is None or not all(isinstance(o, str) for o in items):
            raise TypeError("overrides must be a {key: value} mapping or a list of "
                            f"'key=value' strings, got {overrides!r}")
        overrides = items
    return scenario_from_dict(apply_overrides(scenario_to_dict(scenario), overrides))


def spec_header(data: dict, known_keys: set[str], kind: str,
                base_dir: Path | None) -> tuple[str, tuple[str, ...]]:
    """The scenario and the ``--set`` overrides of a sweep or tuning spec (`kind`).

    Unknown top-level keys are errors; a scenario that is not built in is looked up
    relative to the spec's directory first.
    """
    for key in data:
        if key not in known_keys:
            raise ScenarioError(f"unknown key '{key}' in the {kind} spec; known keys: "
                                + ", ".join(sorted(known_keys)))
    if "scenario" not in data:
        raise ScenarioError(f"a {kind} spec needs a 'scenario' (a built-in name or a file)")
    scenario = str(data["scenario"])
    if scenario not in BUILTIN_SCENARIOS and base_dir is not None:
        candidate = base_dir / scenario
        if candidate.exists():
            scenario = str(candidate)
    overrides = data.get("set", [])
    if isinstance(overrides, str) or not all(isinstance(o, str) for o in overrides):
        raise ScenarioError("'set' must be a list of \"key=value\" strings")
    return scenario, tuple(overrides)


def load_spec_file(source: str | Path, kind: str, defaults, from_dict, *,
                   is_spec=lambda data: "scenario" in data):
    """A tuning or falsification spec (`kind`) from a TOML file, or `defaults(source)`
    when `source` is a scenario: a built-in name, or a file that `is_spec` says is not
    a spec. `from_dict(data, base_dir=...)` builds the spec from its tables."""
    text = str(source)
    path = Path(text)
    if text in BUILTIN_SCENARIOS:
        return defaults(text)
    if not path.exists():
        raise ScenarioError(f"no {kind} spec or scenario named {text!r}")
    data = read_toml_file(path, f"{kind} spec")
    if not is_spec(data):
        if "leaders" not in data and "followers" not in data:  # neither one nor the other
            raise ScenarioError(
                f"{path} is neither a {kind} spec (it has no 'scenario' key, e.g. scenario = "
                f"\"example1\") nor a scenario file (no [leaders] or [[followers]] tables)")
        return defaults(text)  # a scenario file: the defaults
    return from_dict(data, base_dir=path.parent)


def load_scenario(source: str | Path, overrides: dict | list[str] | tuple[str, ...] = (),
                  *, seed: int | None = None) -> Scenario:
    """Load a built-in scenario (``"example1"``, ``"example2"``) or a TOML file.

    Args:
        source: a built-in name (`BUILTIN_SCENARIOS`) or a path to a ``.toml`` file.
        overrides: ``{key: value}``, or ``key=value`` strings as ``ccdt run --set``
            takes them (see `apply_overrides`).
        seed: if given, replaces ``initial.seed`` (after the overrides).

    Returns:
        A validated `Scenario` (its assumptions are checked by
            `check_assumptions`, not here).

    Raises:
        ScenarioError: no such built-in or file, the file is not TOML, an override is
            invalid, or the tables are not a valid scenario.
    """
    data = apply_overrides(load_scenario_dict(source), overrides)
    if seed is not None:
        data.setdefault("initial", {})["seed"] = int(seed)
    return scenario_from_dict(data)

