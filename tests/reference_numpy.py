"""An independent, plain-NumPy transcription of the paper's closed loop.

Written agent by agent, straight from the equations, with the Kronecker form
Φ̂_i = I_q ⊗ M_i − Ŝ_iᵀ ⊗ N_i of EQ48 and the Kronecker form of EQ13 — the opposite of
the JAX code's choices — so that agreement between the two is evidence, not echo.
It shares nothing with ccdt_jax except the Scenario data and the CARE gains P_i, K_i.
"""

from __future__ import annotations

import numpy as np
import scipy.integrate


def vec(X):
    return X.reshape(-1, order="F")


def unvec(v, rows):
    return v.reshape((rows, -1), order="F")


class ReferenceLoop:
    """The closed loop of EQ1, EQ2/EQ9, EQ15, EQ200, EQ48 and EQ58–EQ65."""

    def __init__(self, scenario, design, single_layer=False):
        self.sc = scenario
        self.single_layer = single_layer  # observers/estimators on CPL data (FDI, camouflage)
        self.cut_a, self.cut_g = scenario.dos_edge_masks
        self.S = scenario.leaders.S
        self.R = scenario.leaders.R
        self.q = self.S.shape[0]
        self.p = self.R.shape[0]
        self.Upsilon = np.vstack([self.S, self.R])
        self.N = scenario.n_followers
        self.M = scenario.n_leaders
        self.a = scenario.graph.adjacency
        self.g = scenario.graph.pinning
        self.mu1, self.mu2, self.mu3 = scenario.gains.mu1, scenario.gains.mu2, scenario.gains.mu3
        self.omega = scenario.gains.omega
        self.dbar = design.dbar
        self.G = design.G
        self.P = [f.P for f in design.followers]
        self.K = [f.K for f in design.followers]
        self.fol = scenario.followers
        self.attack_intervals = scenario.dos.intervals_until(scenario.simulation.t_final + 10)

    # -- DoS ---------------------------------------------------------------------
    def attacked(self, t):
        iv = self.attack_intervals
        return bool(np.any((t >= iv[:, 0]) & (t < iv[:, 1])))

    # -- flat packing --------------------------------------------------------------
    def sizes(self):
        out = [("xk", k, self.q) for k in range(self.M)]
        for i, f in enumerate(self.fol):
            n, m = f.state_size, f.input_size
            out += [("U", i, (self.p + self.q) * self.q), ("z", i, self.q), ("x", i, n),
                    ("D", i, (n + m) * self.q), ("rho", i, 1), ("E", i, 1)]
        return out

    def unpack(self, y):
        st = {"xk": [None] * self.M}
        for key in ("U", "z", "x", "D", "rho", "E"):
            st[key] = [None] * self.N
        pos = 0
        for key, i, size in self.sizes():
            chunk = y[pos:pos + size]
            pos += size
            if key == "U":
                chunk = unvec(chunk, self.p + self.q)
            elif key in ("rho", "E"):
                chunk = float(chunk[0])
            st[key][i] = chunk
        return st

    def pack(self, st):
        parts = []
        for key, i, _ in self.sizes():
            value = st[key][i]
            if key == "U":
                value = vec(value)
            parts.append(np.atleast_1d(np.asarray(value, dtype=float)))
        return np.concatenate(parts)

    # -- the equations -------------------------------------------------------------
    def controller(self, t, st, i):
        f = self.fol[i]
        n, m = f.state_size, f.input_size
        Y = unvec(st["D"][i], n + m)
        Pi, Gam = Y[:n], Y[n:]
        zeta = st["z"][i]
        eps = st["x"][i] - Pi @ zeta  # EQ58
        row = eps @ self.P[i] @ f.B  # ε_iᵀ P_i B_i
        s = np.linalg.norm(row)
        chi_hat = f.B.T @ self.P[i] @ eps / (s + self.omega) * st["rho"][i]
        u = Gam @ zeta + self.K[i] @ eps - chi_hat
        chi = f.attack(t)
        return eps, s, chi_hat, u, chi

    def fdi(self, t, sender, receiver):
        """δ(t) on the link sender → receiver, summed over the scenario's FDI attacks."""
        total = np.zeros(self.q)
        for a in self.sc.fdi:
            if a.sender == sender and a.receiver == receiver:
                total = total + np.asarray(a.bias, float) + np.asarray(a.slope, float) * t
        return total

    def rhs_state(self, t, st):
        attacked = 1.0 if self.attacked(t) else 0.0
        d = self.a * (1.0 - attacked * self.cut_a)
        dk = self.g * (1.0 - attacked * self.cut_g)
        out = {key: [None] * len(val) for key, val in st.items()}
        for k in range(self.M):
            out["xk"][k] = self.S @ st["xk"][k]  # EQ1
        names = [f.name for f in self.fol]
        leader_names = list(self.sc.leaders.names)
        attackers = self.sc.camouflage if self.single_layer else ()
        for c, attacker in enumerate(attackers):
            S_c = self.S if attacker.S is None else np.asarray(attacker.S)
            out["xc"][c] = S_c @ st["xc"][c]
        for i, f in enumerate(self.fol):
            n, m = f.state_size, f.input_size
            # EQ15
            acc = np.zeros_like(st["U"][i])
            for j in range(self.N):
                acc += d[i, j] * (st["U"][j] - st["U"][i])
            for k in range(self.M):
                acc += dk[i, k] * (self.Upsilon - st["U"][i])
            for c, attacker in enumerate(attackers):  # a fake leader's model
                if f.name in attacker.targets:
                    w = np.broadcast_to(attacker.weights, (len(attacker.targets),))[
                        list(attacker.targets).index(f.name)]
                    S_c = self.S if attacker.S is None else np.asarray(attacker.S)
                    acc += w * (np.vstack([S_c, self.R]) - st["U"][i])
            out["U"][i] = self.mu1 * acc
            S_hat = st["U"][i][: self.q]
            R_hat = st["U"][i][self.q:]
            # EQ200
            acc = np.zeros(self.q)
            for j in range(self.N):
                sent = st["z"][j]
                if self.single_layer:
                    sent = sent + self.fdi(t, names[j], f.name)
                acc += d[i, j] * (sent - st["z"][i])
            for k in range(self.M):
                sent = st["xk"][k]
                if self.single_layer:
                    sent = sent + self.fdi(t, leader_names[k], f.name)
                acc += dk[i, k] * (sent - st["z"][i])
            for c, attacker in enumerate(attackers):
                if f.name in attacker.targets:
                    w = np.broadcast_to(attacker.weights, (len(attacker.targets),))[
                        list(attacker.targets).index(f.name)]
                    acc += w * (st["xc"][c] - st["z"][i])
            out["z"][i] = S_hat @ st["z"][i] + self.mu2 * self.G @ acc
            # EQ48 in Kronecker form
            Mi = np.block([[f.A, f.B], [f.C, np.zeros((self.p, m))]])
            Ni = np.zeros((n + self.p, n + m))
            Ni[:n, :n] = np.eye(n)
            Phi_hat = np.kron(np.eye(self.q), Mi) - np.kron(S_hat.T, Ni)
            R_star = vec(np.vstack([np.zeros((n, self.q)), R_hat]))
            out["D"][i] = -self.mu3 * Phi_hat.T @ (Phi_hat @ st["D"][i] - R_star)
            # EQ58-EQ65 and the plant EQ2 with EQ9
            eps, s, chi_hat, u, chi = self.controller(t, st, i)
            out["x"][i] = f.A @ st["x"][i] + f.B @ (u + chi)
            if s >= self.dbar:
                out["rho"][i] = s + 2 * self.omega
            else:
                out["rho"][i] = s + 2 * self.omega * s / self.dbar
            out["E"][i] = float(u @ u)
        return out

    def rhs(self, t, y):
        return self.pack(self.rhs_state(t, self.unpack(y)))

    # -- outputs -------------------------------------------------------------------
    def containment_error(self, st):
        """EQ13 written with the Kronecker products, as in the paper."""
        L = np.diag(self.a.sum(axis=1)) - self.a
        Ip = np.eye(self.p)
        psis = [L / self.M + np.diag(self.g[:, k]) for k in range(self.M)]
        y = np.concatenate([f.C @ st["x"][i] for i, f in enumerate(self.fol)])
        total = sum(np.kron(P, Ip) for P in psis)
        ones = np.ones(self.N)
        rhs = sum(np.kron(P, Ip) @ np.kron(ones, self.R @ st["xk"][k])
                  for k, P in enumerate(psis))
        return (y - np.linalg.solve(total, rhs)).reshape(self.N, self.p)

    # -- integration -----------------------------------------------------------------
    def solve(self, y0, ts, rtol=1e-10, atol=1e-12):
        """DOP853 restarted at every DoS switch, evaluated at `ts`."""
        t_final = ts[-1]
        switches = self.attack_intervals.reshape(-1)
        switches = switches[(switches > ts[0]) & (switches < t_final)]
        edges = np.concatenate([[ts[0]], switches, [t_final]])
        out = np.empty((ts.shape[0], y0.shape[0]))
        y = y0
        for a, b in zip(edges[:-1], edges[1:]):
            # This segment owns the ts in [a, b); the last one also owns t_final.
            mask = (ts >= a) & ((ts < b) if b < t_final else (ts <= b))
            t_eval = np.union1d(ts[mask], [b])
            sol = scipy.integrate.solve_ivp(
                self.rhs, (a, b), y, method="DOP853", rtol=rtol, atol=atol, t_eval=t_eval
            )
            if not sol.success:
                raise RuntimeError(sol.message)
            keep = np.isin(t_eval, ts[mask])
            out[mask] = sol.y.T[keep]
            y = sol.y[:, -1]
        return out


def reference_state_from_jax(loop: ReferenceLoop, state, params) -> dict:
    """The same state as ReferenceLoop's per-agent dict, read from a ClosedLoopState."""
    st = {"xk": [np.asarray(x) for x in state.leader_states],
          "U": [np.asarray(u) for u in state.leader_model_estimate],
          "z": [np.asarray(z) for z in state.state_estimate]}
    for key in ("x", "D", "rho", "E"):
        st[key] = [None] * loop.N
    for group_state, group in zip(state.groups, params.groups):
        members = np.asarray(group.index)
        for row, i in enumerate(members):
            st["x"][i] = np.asarray(group_state.plant_state[row])
            st["D"][i] = vec(np.asarray(group_state.regulator_solution_estimate[row]))
            st["rho"][i] = float(group_state.adaptive_gain[row])
            st["E"][i] = float(group_state.control_energy[row])
    return st
