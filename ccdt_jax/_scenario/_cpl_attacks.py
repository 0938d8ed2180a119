"""Attacks on the cyber-physical layer's communication: FDI and camouflage.

The twin-layer scheme never uses data sent over the CPL, so these attacks cannot reach
it; they reach the single-layer baseline (``ccdt compare``), which runs the same
observers and estimators on CPL data.

- FDI on a link j → i (the paper's ȳ_{i,j} in ξ̄_i): the value follower i receives from
  node j is the sent one plus δ_ij(t) = bias + slope·t.
- Camouflage: an attacker node l poses as a leader. It runs its own dynamics
  ẋ_l = S_l x_l and feeds x_l and its model [S_l; R] to chosen followers with weights
  c_il (the paper's Σ_l c_il(y_l − ȳ_{i,i})).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._errors import ScenarioError
from ._validate import _number_or_vector


@dataclass(frozen=True)
class FDIAttack:
    """δ(t) = bias + slope·t added to what `receiver` gets from `sender` over the CPL.

    `sender` is a follower or leader name, `receiver` a follower name; `bias` and
    `slope` are numbers or vectors of the leader state size q (the baseline sends state
    estimates, as the twin layer would).
    """

    sender: str
    receiver: str
    bias: object = 0.0
    slope: object = 0.0

    def resolve(self, followers: list[str], leaders: list[str], q: int, where: str):
        """(sender index, sender is a leader, receiver index, bias, slope), validated."""
        if self.receiver not in followers:
            raise ScenarioError(f"{where}: receiver {self.receiver!r} is not a follower "
                                f"(followers: {followers})")
        if self.sender in followers:
            sender, is_leader = followers.index(self.sender), False
        elif self.sender in leaders:
            sender, is_leader = leaders.index(self.sender), True
        else:
            raise ScenarioError(f"{where}: sender {self.sender!r} is neither a follower nor a "
                                f"leader (followers: {followers}, leaders: {leaders})")
        return (sender, is_leader, followers.index(self.receiver),
                _number_or_vector(self.bias, q, f"{where}.bias"),
                _number_or_vector(self.slope, q, f"{where}.slope"))


@dataclass(frozen=True)
class CamouflageAttacker:
    """An attacker node that poses as a leader to `targets`, with weights c_il.

    - `initial_state`: x_l(0), of the leader state size q.
    - `S`: its dynamics (default: the leaders' S, so it looks like a leader).
    """

    name: str
    targets: tuple[str, ...]
    initial_state: object
    weights: object = 1.0
    S: object = None

    def resolve(self, followers: list[str], S_leaders: np.ndarray, where: str):
        """(target indices, weights, x_l(0), S_l), validated."""
        q = S_leaders.shape[0]
        targets = tuple(self.targets)
        if not targets:
            raise ScenarioError(f"{where}: targets must name at least one follower")
        twice = sorted({t for t in targets if targets.count(t) > 1})
        if twice:
            raise ScenarioError(f"{where}: targets name {twice[0]!r} twice; give each "
                                "follower once, with its weight")
        missing = [t for t in targets if t not in followers]
        if missing:
            raise ScenarioError(f"{where}: targets {missing} are not followers "
                                f"(followers: {followers})")
        weights = _number_or_vector(self.weights, len(targets), f"{where}.weights")
        if np.any(weights <= 0):
            raise ScenarioError(f"{where}.weights must be positive, got {weights.tolist()}")
        x0 = _number_or_vector(self.initial_state, q, f"{where}.initial_state")
        S = S_leaders if self.S is None else np.asarray(self.S, dtype=float)
        if S.shape != (q, q) or not np.all(np.isfinite(S)):
            raise ScenarioError(f"{where}.S must be a finite {q}x{q} matrix")
        return [followers.index(t) for t in targets], weights, x0, S
