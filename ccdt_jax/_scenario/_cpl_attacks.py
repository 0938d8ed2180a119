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
from typing import Any

import numpy as np

from .._errors import ScenarioError
from ._validate import _number_or_vector


@dataclass(frozen=True)
class FDIAttack:
    """δ(t) = bias + slope·t added to what `receiver` gets from `sender` over the CPL.

    `sender` is a follower or leader name, `receiver` a follower name; `bias` and
    `slope` are numbers or vectors of the leader state size q (the baseline sends state
    estimates, as the twin layer would).

    It falsifies the paper's received value ȳ_{i,j} in ξ̄_i. Only the single-layer
    baseline uses CPL data, so only it is reached; the twin layer is immune.

    Attributes:
        sender: the name of the sending follower j or leader k.
        receiver: the name of the receiving follower i; the graph must have the link
            `sender` → `receiver` (checked when the `Scenario` is built).
        bias: δ(0): a number (every component) or a vector of size q (default 0).
        slope: dδ/dt, per second: a number or a vector of size q (default 0).
    """

    sender: str
    receiver: str
    bias: Any = 0.0
    slope: Any = 0.0

    def resolve(self, followers: list[str], leaders: list[str], q: int, where: str):
        """(sender index, sender is a leader, receiver index, bias, slope), validated.

        Args:
            followers: the scenario's follower names, in order.
            leaders: the scenario's leader names, in order.
            q: the leader state size (the length of `bias` and `slope`).
            where: how the messages name this attack (e.g. "fdi.0").

        Returns:
            (tuple[int, bool, int, numpy.ndarray, numpy.ndarray]): the sender's index
                (among followers or leaders), whether it is a leader, the receiver's
                index, and `bias` and `slope` as (q,) arrays.

        Raises:
            ScenarioError: a name is unknown, or `bias` or `slope` is not a finite
                number or a vector of size q.
        """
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

    It runs ẋ_l = S_l x_l and feeds x_l and its model [S_l; R] to its targets, the
    paper's Σ_l c_il(y_l − ȳ_{i,i}); only the single-layer baseline is reached.

    Attributes:
        name: the attacker's label (unique among a scenario's attackers).
        targets: the names of the followers it feeds, at least one, each once.
        initial_state: x_l(0): a number (every component) or a vector of the leader
            state size q.
        weights: c_il, > 0: a number (every target) or one per target (default 1).
        S: its dynamics S_l, a finite (q, q) matrix; None (the default) means the
            leaders' S, so it looks like a leader.
    """

    name: str
    targets: tuple[str, ...]
    initial_state: Any
    weights: Any = 1.0
    S: Any = None

    def resolve(self, followers: list[str], S_leaders: np.ndarray, where: str):
        """(target indices, weights, x_l(0), S_l), validated.

        Args:
            followers: the scenario's follower names, in order.
            S_leaders: the leaders' S, shape (q, q) (the default S_l).
            where: how the messages name this attacker (e.g. "camouflage.0").

        Returns:
            (tuple[list[int], numpy.ndarray, numpy.ndarray, numpy.ndarray]): the targets'
                follower indices, the weights (one per target), x_l(0) (q,) and S_l
                (q, q).

        Raises:
            ScenarioError: `targets` is empty, names a follower twice or a non-follower;
                a weight is not positive; or `initial_state` or `S` does not fit q.
        """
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
