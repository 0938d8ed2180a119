"""The search space: a point of the unit cube → an admissible scenario.

A candidate has two parts, because the loop's structure makes one of them cheap to
vary: runs that share a DoS schedule (and camouflage weights) share the twin layer, so
one engine block integrates one *schedule* with many *variants*.

- The **schedule part** (2K + 1 coordinates, plus the camouflage weights on the single
  layer): K attack intervals as K durations and K + 1 gaps, each a positive weight,
  normalized to fill [0, t_final]; then repaired into the admissible set
  (`._admissible`).
- The **variant part**: per follower, the actuation attack of its kind (EQ9: slope and
  offset; a ``ramp_sine``'s amplitude, frequency and phase; a piecewise-linear kind's
  knot values at its own knot times) with sup_t ‖dχ_i/dt‖ scaled into the scenario's d̄
  (Assumption 5), so ē_i stays what it is; x_i(0) and ζ_i(0) in a box; on the single
  layer, every FDI entry's bias and slope in a box.

`SearchSpace.scenario` turns a decoded candidate into an ordinary
[`Scenario`][ccdt_jax.Scenario] (explicit ``dos.intervals``, attacks and initial states, d̄ fixed):
what the engine integrates, and what ``worst_scenario.toml`` holds.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._design import Design
from .._scenario import (
    DoSSchedule,
    RampAttack,
    RampSineAttack,
    SampledAttack,
    Scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from ._admissible import DoSBounds, continued, repair
from ._spec import FalsifySpec


@dataclass(frozen=True)
class Dimension:
    """One coordinate block of the cube: `name`, its `size`."""

    name: str
    size: int


@dataclass
class Decoded:
    """A decoded part and whether decoding had to repair it (None: nothing to decode)."""

    values: dict
    repaired: bool = False


class SearchSpace:
    """The dimensions of a search on one layer, and the decoding of its points.

    **Arguments:** the spec, the scenario (with its CPL attacks on the single layer), its
    design, the admissible DoS bounds, and the layer.
    """

    def __init__(self, spec: FalsifySpec, scenario: Scenario, design: Design,
                 bounds: DoSBounds, layer: str):
        self.spec, self.scenario, self.design, self.bounds = spec, scenario, design, bounds
        self.layer = layer
        self.t_final = scenario.simulation.t_final
        self.dbar = float(design.dbar)
        init = scenario.initial
        self.initial_box = spec.initial_box or (
            (init.low, init.high) if init.distribution == "uniform"
            else (-3.0 * init.scale, 3.0 * init.scale))
        single = layer == "single" and spec.cpl
        schedule: list[Dimension] = []
        if spec.dos:
            schedule.append(Dimension("dos.weights", 2 * spec.intervals + 1))
        self.camouflage_boxes = []
        if single:
            for k, c in enumerate(scenario.camouflage):
                w = np.atleast_1d(np.asarray(c.weights, dtype=float))
                w = np.broadcast_to(w, (len(c.targets),))
                box = spec.camouflage_weight or (0.1 * float(w.min()), float(w.max()))
                self.camouflage_boxes.append(box)
                schedule.append(Dimension(f"camouflage.{k}.weights", len(c.targets)))
        variant: list[Dimension] = []
        if spec.attacks:
            for f in scenario.followers:
                m = f.input_size
                attack = f.actuation_attack
                variant += [Dimension(f"{f.name}.attack.slope", m),
                            Dimension(f"{f.name}.attack.offset", m)]
                if attack.sinusoid is not None:
                    variant += [Dimension(f"{f.name}.attack.{k}", m)
                                for k in ("amplitude", "frequency", "phase")]
                times, _ = attack.knots(self.t_final)
                if times.shape[0] >= 2:
                    variant.append(Dimension(f"{f.name}.attack.knot_rates",
                                             (times.shape[0] - 1) * m))
        if spec.initial:
            q = scenario.leaders.state_size
            for f in scenario.followers:
                variant += [Dimension(f"{f.name}.initial_state", f.state_size),
                            Dimension(f"{f.name}.initial_estimate", q)]
        self.fdi_boxes = []
        if single:
            q = scenario.leaders.state_size
            for k, a in enumerate(scenario.fdi):
                bias = spec.fdi_bias if spec.fdi_bias is not None else float(
                    np.max(np.abs(a.bias)))
                slope = spec.fdi_slope if spec.fdi_slope is not None else float(
                    np.max(np.abs(a.slope)))
                self.fdi_boxes.append((bias, slope))
                variant += [Dimension(f"fdi.{k}.bias", q), Dimension(f"fdi.{k}.slope", q)]
        self.schedule_dims, self.variant_dims = schedule, variant

    @property
    def schedule_size(self) -> int:
        return sum(d.size for d in self.schedule_dims)

    @property
    def variant_size(self) -> int:
        return sum(d.size for d in self.variant_dims)

    @staticmethod
    def _split(z: np.ndarray, dims: list[Dimension]) -> dict[str, np.ndarray]:
        out, at = {}, 0
        for d in dims:
            out[d.name] = np.asarray(z[at:at + d.size], dtype=float)
            at += d.size
        return out

    def decode_schedule(self, z: np.ndarray) -> Decoded:
        """The schedule part: DoS intervals (repaired into the admissible set) and the
        camouflage weights."""
        parts = self._split(z, self.schedule_dims)
        values, repaired = {}, False
        if "dos.weights" in parts:
            w = 1e-3 + np.clip(parts["dos.weights"], 0.0, 1.0)
            lengths = self.t_final * w / w.sum()
            gaps, durations = lengths[0::2], lengths[1::2]  # K + 1 gaps, K durations
            starts = np.cumsum(gaps[:-1] + np.concatenate([[0.0], durations[:-1]]))
            intervals = np.stack([starts, starts + durations], axis=1)
            intervals, repaired = repair(intervals, self.t_final, self.bounds)
            values["intervals"] = intervals
        for k, box in enumerate(self.camouflage_boxes):
            lo, hi = box
            values[f"camouflage.{k}"] = lo + (hi - lo) * np.clip(
                parts[f"camouflage.{k}.weights"], 0.0, 1.0)
        return Decoded(values, repaired)

    def decode_variant(self, z: np.ndarray) -> Decoded:
        """The variant part: actuation attacks within d̄, initial states, FDI."""
        parts = {k: np.clip(v, 0.0, 1.0) for k, v in self._split(z, self.variant_dims).items()}
        values, repaired = {}, False
        spec = self.spec
        if spec.attacks:
            for f in self.scenario.followers:
                attack, fixed = self._attack(f, parts)
                values[f"{f.name}.attack"] = attack
                repaired |= fixed
        if spec.initial:
            lo, hi = self.initial_box
            for f in self.scenario.followers:
                for key in ("initial_state", "initial_estimate"):
                    values[f"{f.name}.{key}"] = lo + (hi - lo) * parts[f"{f.name}.{key}"]
        for k, (bias, slope) in enumerate(self.fdi_boxes):
            values[f"fdi.{k}.bias"] = bias * (2 * parts[f"fdi.{k}.bias"] - 1)
            values[f"fdi.{k}.slope"] = slope * (2 * parts[f"fdi.{k}.slope"] - 1)
        return Decoded(values, repaired)

    def _attack(self, follower, parts):
        """A follower's attack from its coordinates, and whether its rate had to be
        scaled into d̄ (Assumption 5)."""
        name, dbar, spec = follower.name, self.dbar, self.spec
        slope = dbar * (2 * parts[f"{name}.attack.slope"] - 1)
        offset = spec.offset * (2 * parts[f"{name}.attack.offset"] - 1)
        rate = float(np.linalg.norm(slope))
        sine = None
        if f"{name}.attack.amplitude" in parts:
            amplitude = spec.amplitude * parts[f"{name}.attack.amplitude"]
            frequency = spec.frequency * parts[f"{name}.attack.frequency"]
            phase = 2 * math.pi * parts[f"{name}.attack.phase"]
            sine = [amplitude, frequency, phase]
            rate += float(np.linalg.norm(2 * math.pi * frequency * amplitude))
        knots = None
        if f"{name}.attack.knot_rates" in parts:
            times, values = follower.attack.knots(self.t_final)
            m = follower.input_size
            rates = dbar * (2 * parts[f"{name}.attack.knot_rates"].reshape(-1, m) - 1)
            knots = [times, rates]
            rate += float(np.max(np.linalg.norm(rates, axis=1)))
        scale = 1.0
        if rate > dbar:
            scale = dbar / rate * (1 - 1e-12)
        slope = slope * scale
        if sine is not None:
            sine[0] = sine[0] * scale
        if knots is not None:
            times, rates = knots
            increments = rates * scale * np.diff(times)[:, None]
            values = np.vstack([np.zeros((1, rates.shape[1])), np.cumsum(increments, axis=0)])
            return SampledAttack(slope=slope, offset=offset, times=times,
                                 values=values), scale < 1
        if sine is not None:
            return RampSineAttack(slope=slope, offset=offset, amplitude=sine[0],
                                  frequency=sine[1], phase=sine[2]), scale < 1
        return RampAttack(slope=slope, offset=offset), scale < 1

    def scenario_of(self, schedule: Decoded, variant: Decoded) -> Scenario:
        """The candidate as an ordinary scenario: explicit DoS intervals, attacks and
        initial states, and d̄ fixed at the scenario's (so ē_i does not move)."""
        base = self.scenario
        s, v = schedule.values, variant.values
        followers = []
        for f in base.followers:
            changes = {}
            if f"{f.name}.attack" in v:
                changes["attack"] = v[f"{f.name}.attack"]
            if f"{f.name}.initial_state" in v:
                changes["initial_state"] = v[f"{f.name}.initial_state"]
                changes["initial_estimate"] = v[f"{f.name}.initial_estimate"]
            followers.append(dataclasses.replace(f, **changes) if changes else f)
        dos = base.dos
        if "intervals" in s:
            intervals = np.asarray(s["intervals"])
            sim = base.simulation
            if sim.until == "steady":  # the pattern of [0, t_final], repeated to max_t_final
                periods = math.ceil(sim.max_t_final / self.t_final)
                intervals = continued(intervals, self.t_final, periods)
                intervals = intervals[intervals[:, 0] < sim.max_t_final]
            dos = DoSSchedule(intervals=tuple(map(tuple, intervals)), edges=dos.edges)
        fdi = tuple(dataclasses.replace(a, bias=v[f"fdi.{k}.bias"], slope=v[f"fdi.{k}.slope"])
                    if f"fdi.{k}.bias" in v else a for k, a in enumerate(base.fdi))
        camouflage = tuple(dataclasses.replace(c, weights=s[f"camouflage.{k}"])
                           if f"camouflage.{k}" in s else c
                           for k, c in enumerate(base.camouflage))
        gains = dataclasses.replace(base.gains, dbar=self.dbar)
        return _unchecked(base, followers=tuple(followers), dos=dos, gains=gains, fdi=fdi,
                          camouflage=camouflage, name=f"{base.name}-candidate")

    def checked_scenario_of(self, schedule: Decoded, variant: Decoded) -> Scenario:
        """`scenario_of`, validated as a loaded scenario is (through its TOML
        tables): what a report writes."""
        return scenario_from_dict(scenario_to_dict(self.scenario_of(schedule, variant)))

    def dimensions(self) -> dict:
        """JSON-ready: the names and sizes of the schedule and variant coordinates."""
        return {"schedule": {d.name: d.size for d in self.schedule_dims},
                "variant": {d.name: d.size for d in self.variant_dims}}



def _unchecked(base: Scenario, **changes) -> Scenario:
    """`base` with `changes`, without [`Scenario`][ccdt_jax.Scenario]'s validation.

    A candidate changes only what decoding built valid by construction (attacks sized
    to their followers, initial states of the right shapes, admissible intervals), and
    validating every follower's matrices again costs about 6 ms a candidate, as much as
    its share of the solve; `SearchSpace.checked_scenario_of` validates the
    scenarios that are reported.
    """
    out = copy.copy(base)
    for key, value in changes.items():
        object.__setattr__(out, key, value)
    return out
