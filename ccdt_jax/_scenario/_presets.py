"""The named CPL attacks of ``ccdt compare`` and of sweeps (``attack = ...``), each with a
documented default strength.

Each preset turns a scenario into the same scenario under that attack, on top of its
own DoS schedule and actuation attacks:

- ``none``: no attack on CPL data.
- ``fdi``: every CPL link (follower → follower and leader → follower) carries
  δ(t) = `FDI_BIAS` + `FDI_SLOPE`·t in every component of the transmitted estimate.
- ``camouflage``: one attacker, "C1", with the leaders' dynamics S and the initial state
  `CAMOUFLAGE_OFFSET` × (the mean of the leaders' initial states), poses as a leader to
  every follower that a real leader pins, with weight `CAMOUFLAGE_WEIGHT`.
- ``composite``: ``fdi`` and ``camouflage`` at once.
- ``scenario``: the scenario's own ``[[fdi]]`` and ``[[camouflage]]`` tables.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import ScenarioError
from ._cpl_attacks import CamouflageAttacker, FDIAttack
from ._model import Scenario
from ._toml import load_scenario, override_scenario, parse_overrides

FDI_BIAS = 1.0
FDI_SLOPE = 0.05
CAMOUFLAGE_OFFSET = 3.0
CAMOUFLAGE_WEIGHT = 1.0


def _fdi_on_every_link(scenario: Scenario) -> tuple[FDIAttack, ...]:
    followers = [f.name for f in scenario.followers]
    leaders = list(scenario.leaders.names)
    A, G = scenario.graph.adjacency, scenario.graph.pinning
    attacks = []
    for i, receiver in enumerate(followers):
        senders = [followers[j] for j in np.flatnonzero(A[i])]
        senders += [leaders[k] for k in np.flatnonzero(G[i])]
        attacks += [FDIAttack(sender, receiver, FDI_BIAS, FDI_SLOPE) for sender in senders]
    return tuple(attacks)


def _camouflage_on_pinned(scenario: Scenario) -> tuple[CamouflageAttacker, ...]:
    pinned = np.flatnonzero(scenario.graph.pinning.sum(axis=1) > 0)
    x0 = CAMOUFLAGE_OFFSET * np.mean(scenario.leaders.initial_states, axis=0)
    targets = tuple(scenario.followers[i].name for i in pinned)
    return (CamouflageAttacker("C1", targets, x0.tolist(), CAMOUFLAGE_WEIGHT),)


def _describe(scenario: Scenario) -> dict:
    return {
        "fdi": [{"sender": a.sender, "receiver": a.receiver,
                 "bias": np.asarray(a.bias, dtype=float).tolist(),
                 "slope": np.asarray(a.slope, dtype=float).tolist()} for a in scenario.fdi],
        "camouflage": [{"name": a.name, "targets": list(a.targets),
                        "weights": np.asarray(a.weights, dtype=float).tolist(),
                        "initial_state": np.asarray(a.initial_state, dtype=float).tolist()}
                       for a in scenario.camouflage],
    }


ATTACKS = {
    "none": "no attack on CPL data",
    "fdi": f"FDI on every CPL link: delta(t) = {FDI_BIAS:g} + {FDI_SLOPE:g} t per component",
    "camouflage": (f"camouflage: attacker C1 (leader dynamics, x(0) = {CAMOUFLAGE_OFFSET:g} x "
                   f"mean leader state) feeds every pinned follower, weight "
                   f"{CAMOUFLAGE_WEIGHT:g}"),
    "composite": "fdi and camouflage together",
    "scenario": "the scenario's own [[fdi]] and [[camouflage]] tables",
}
"""The named CPL attacks (``ccdt compare --attack``, a sweep's ``attack = ...``): each
name ("none", "fdi", "camouflage", "composite", "scenario") mapped to a one-line
description of what it applies, with its default strengths (`FDI_BIAS`, `FDI_SLOPE`,
`CAMOUFLAGE_OFFSET`, `CAMOUFLAGE_WEIGHT`). They reach only the single-layer baseline."""


def with_attack(scenario: Scenario, attack: str) -> tuple[Scenario, dict]:
    """The scenario under the named attack, and a JSON-ready description of it.

    Every name but "scenario" replaces the scenario's own FDI and camouflage attacks
    ("none" removes them); its DoS schedule and actuation attacks are kept.

    Args:
        scenario: the scenario to attack.
        attack: a name in `ATTACKS`.

    Returns:
        The attacked scenario, and a dict with the attack's `name`, its `description`
            (from `ATTACKS`) and the `fdi` and `camouflage` attacks it holds (sender,
            receiver, bias and slope; name, targets, weights and initial state).

    Raises:
        ScenarioError: `attack` is not a name in `ATTACKS`, or it is "scenario" and the
            scenario has no FDI or camouflage attack.
    """
    if attack not in ATTACKS:
        raise ScenarioError(f"--attack must be one of {', '.join(ATTACKS)}, got {attack!r}")
    if attack == "scenario":
        if not (scenario.fdi or scenario.camouflage):
            raise ScenarioError("--attack scenario: this scenario has no [[fdi]] or "
                                "[[camouflage]] tables")
        attacked = scenario
    else:
        fdi = _fdi_on_every_link(scenario) if attack in ("fdi", "composite") else ()
        camouflage = (_camouflage_on_pinned(scenario) if attack in ("camouflage", "composite")
                      else ())
        attacked = dataclasses.replace(scenario, fdi=fdi, camouflage=camouflage)
    return attacked, {"name": attack, "description": ATTACKS[attack], **_describe(attacked)}


def is_cpl_override(item: str) -> bool:
    """An override (``key=value``, or its key) of an ``[[fdi]]`` or ``[[camouflage]]``
    field."""
    return item.split("=", 1)[0].strip().split(".")[0] in ("fdi", "camouflage")


def load_attacked_scenario(source, overrides=(), *, attack: str | None = None,
                           seed: int | None = None) -> Scenario:
    """[`load_scenario`][ccdt_jax.load_scenario] with a named CPL attack applied before the FDI and
    camouflage overrides, so that ``attack = "fdi"`` and ``fdi.*.slope=0.2`` compose: the preset
    puts an FDI attack on every link, the override sets their slope.

    With `attack` None (or "scenario") the scenario's own ``[[fdi]]`` and
    ``[[camouflage]]`` tables are used.

    Args:
        source (str | Path): a built-in scenario name (`BUILTIN_SCENARIOS`) or a path
            to a TOML file.
        overrides (dict | Iterable[str]): ``{key: value}``, or ``key=value`` strings as
            ``--set`` takes them (see `apply_overrides`); those of ``fdi.*`` and
            ``camouflage.*`` keys apply after the preset.
        attack: a name in `ATTACKS`, or None (the default) for the scenario's own CPL
            attacks.
        seed: if given, replaces ``initial.seed``.

    Returns:
        The validated scenario under the attack.

    Raises:
        ScenarioError: the source, an override or the attack is invalid, or the result
            is not a valid scenario.
    """
    values = overrides if isinstance(overrides, dict) else parse_overrides(list(overrides))
    plain = {k: v for k, v in values.items() if not is_cpl_override(k)}
    cpl = {k: v for k, v in values.items() if is_cpl_override(k)}
    if attack in (None, "scenario"):
        return load_scenario(source, plain | cpl, seed=seed)
    scenario, _ = with_attack(load_scenario(source, plain, seed=seed), attack)
    return override_scenario(scenario, cpl) if cpl else scenario
