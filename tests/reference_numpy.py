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
    def sizes(self, plant="x"):
        """(key, agent, size) of the flat state; `plant` names the plant's part ("x", or
        "eps" in error coordinates)."""
        out = [("xk", k, self.q) for k in range(self.M)]
        for i, f in enumerate(self.fol):
            n, m = f.state_size, f.input_size
            out += [("U", i, (self.p + self.q) * self.q), ("z", i, self.q), (plant, i, n),
                    ("D", i, (n + m) * self.q), ("rho", i, 1), ("E", i, 1)]
        return out

    def unpack(self, y, plant="x"):
        st = {"xk": [None] * self.M}
        for key in ("U", "z", plant, "D", "rho", "E"):
            st[key] = [None] * self.N
        pos = 0
        for key, i, size in self.sizes(plant):
            chunk = y[pos:pos + size]
            pos += size
            if key == "U":
                chunk = unvec(chunk, self.p + self.q)
            elif key in ("rho", "E"):
                chunk = float(chunk[0])
            st[key][i] = chunk
        return st

    def pack(self, st, plant="x"):
        parts = []
        for key, i, _ in self.sizes(plant):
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
    def solve(self, y0, ts, rtol=1e-10, atol=1e-12, method="DOP853", rhs=None):
        """scipy's `method` (DOP853 by default) on `rhs` (default: this loop's), restarted
        at every DoS switch, evaluated at `ts`."""
        rhs = self.rhs if rhs is None else rhs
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
                rhs, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=t_eval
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


class ErrorCoordinatesReference:
    """The closed loop in error coordinates, transcribed agent by agent from the paper's
    Kronecker forms, for scipy's implicit Radau.

    Written apart from ``ccdt_jax/_dynamics/_error_coordinates.py``: the regulator
    residual is Φ̂_iΔ̂_i − vec([0; R̂_i]) in Kronecker form, rewritten as
    Φ̂_iΔ̃_i − (S̃_iᵀ ⊗ N_i)Δ_i − vec([0; R̃_i]) with the exact Δ_i from a least-squares
    solve of Φ_iΔ_i = vec([0; R]); the containment weights come from EQ13's Kronecker
    system. The state per follower is Υ̃_i, ζ̃_i, ε_i, Δ̃_i, ρ̂_i and the energy.
    """

    def __init__(self, scenario, design):
        self.loop = ReferenceLoop(scenario, design)
        lp = self.loop
        L = np.diag(lp.a.sum(axis=1)) - lp.a
        # ζ*_i = Σ_k W_ik x_k solves Σ_k (L/M + diag g_k) ζ* = Σ_k (L/M + diag g_k) 1 x_k.
        psis = [L / lp.M + np.diag(lp.g[:, k]) for k in range(lp.M)]
        total = sum(psis)
        self.W = np.linalg.solve(total, np.stack([P @ np.ones(lp.N) for P in psis], axis=1))
        self.Delta, self.Mi, self.Ni = [], [], []
        for f in lp.fol:
            n, m = f.state_size, f.input_size
            Mi = np.block([[f.A, f.B], [f.C, np.zeros((lp.p, m))]])
            Ni = np.zeros((n + lp.p, n + m))
            Ni[:n, :n] = np.eye(n)
            Phi = np.kron(np.eye(lp.q), Mi) - np.kron(lp.S.T, Ni)
            R_star = vec(np.vstack([np.zeros((n, lp.q)), lp.R]))
            delta, *_ = np.linalg.lstsq(Phi, R_star, rcond=None)
            assert np.allclose(Phi @ delta, R_star, atol=1e-10)
            self.Delta.append(delta)
            self.Mi.append(Mi)
            self.Ni.append(Ni)

    def unpack(self, y):
        return self.loop.unpack(y, plant="eps")

    def pack(self, st):
        return self.loop.pack(st, plant="eps")

    def from_original(self, st):
        """The error coordinates of a ReferenceLoop state dict."""
        lp = self.loop
        X = np.stack(st["xk"])
        target = self.W @ X
        out = {"xk": list(st["xk"]), "rho": list(st["rho"]), "E": list(st["E"])}
        out["U"] = [U - lp.Upsilon for U in st["U"]]
        out["z"] = [st["z"][i] - target[i] for i in range(lp.N)]
        out["D"] = [st["D"][i] - self.Delta[i] for i in range(lp.N)]
        out["eps"] = []
        for i, f in enumerate(lp.fol):
            Pi_hat = unvec(st["D"][i], f.state_size + f.input_size)[: f.state_size]
            out["eps"].append(st["x"][i] - Pi_hat @ st["z"][i])
        return out

    def rhs_state(self, t, st):
        lp = self.loop
        attacked = 1.0 if lp.attacked(t) else 0.0
        d = lp.a * (1.0 - attacked * lp.cut_a)
        dk = lp.g * (1.0 - attacked * lp.cut_g)
        X = np.stack(st["xk"])
        target = self.W @ X
        out = {key: [None] * len(val) for key, val in st.items()}
        for k in range(lp.M):
            out["xk"][k] = lp.S @ st["xk"][k]
        for i, f in enumerate(lp.fol):
            n, m = f.state_size, f.input_size
            # Υ̃_i' (EQ15 minus Υ' = 0)
            acc = sum(d[i, j] * (st["U"][j] - st["U"][i]) for j in range(lp.N))
            acc = acc - dk[i].sum() * st["U"][i]
            out["U"][i] = lp.mu1 * acc
            S_tilde, R_tilde = st["U"][i][: lp.q], st["U"][i][lp.q:]
            S_hat = lp.S + S_tilde
            zeta = target[i] + st["z"][i]
            # the coupling of ζ = ζ* + ζ̃; that of ζ* is written out from the leaders
            c = np.zeros(lp.q)
            for j in range(lp.N):
                c += d[i, j] * (st["z"][j] - st["z"][i])
            c -= dk[i].sum() * st["z"][i]
            star = sum(d[i, j] * (self.W[j] - self.W[i]) for j in range(lp.N)) + dk[i] \
                - dk[i].sum() * self.W[i]
            if attacked:  # zero when every link is cut; exactly zero while none is
                c += star @ X
            Gc = lp.mu2 * lp.G @ c
            out["z"][i] = S_hat @ st["z"][i] + S_tilde @ target[i] + Gc
            # EQ48, residual in Kronecker form
            Mi, Ni = self.Mi[i], self.Ni[i]
            Phi_hat = np.kron(np.eye(lp.q), Mi) - np.kron(S_hat.T, Ni)
            residual = (Phi_hat @ st["D"][i] - np.kron(S_tilde.T, Ni) @ self.Delta[i]
                        - vec(np.vstack([np.zeros((n, lp.q)), R_tilde])))
            dD = -lp.mu3 * Phi_hat.T @ residual
            out["D"][i] = dD
            E1 = unvec(residual, n + lp.p)[:n]
            Y_hat = unvec(self.Delta[i] + st["D"][i], n + m)
            Pi_hat, Gamma_hat = Y_hat[:n], Y_hat[n:]
            dPi = unvec(dD, n + m)[:n]
            eps = st["eps"][i]
            row = eps @ lp.P[i] @ f.B
            s = np.linalg.norm(row)
            chi_hat = f.B.T @ lp.P[i] @ eps / (s + lp.omega) * st["rho"][i]
            u = Gamma_hat @ zeta + lp.K[i] @ eps - chi_hat
            chi = f.attack(t)
            out["eps"][i] = ((f.A + f.B @ lp.K[i]) @ eps + E1 @ zeta - Pi_hat @ Gc
                             - dPi @ zeta + f.B @ (chi - chi_hat))
            out["rho"][i] = s + 2 * lp.omega * min(1.0, s / lp.dbar)
            out["E"][i] = float(u @ u)
        return out

    def rhs(self, t, y):
        return self.pack(self.rhs_state(t, self.unpack(y)))

    def containment_error(self, st):
        """e_i = C_iε_i + C_iΠ̃_iζ_i + Rζ̃_i."""
        lp = self.loop
        target = self.W @ np.stack(st["xk"])
        rows = []
        for i, f in enumerate(lp.fol):
            n, m = f.state_size, f.input_size
            Pi_tilde = unvec(st["D"][i], n + m)[:n]
            rows.append(f.C @ st["eps"][i] + f.C @ Pi_tilde @ (target[i] + st["z"][i])
                        + lp.R @ st["z"][i])
        return np.stack(rows)

    def solve(self, y0, ts, rtol=1e-10, atol=1e-12, method="Radau"):
        """scipy's `method` restarted at every DoS switch, evaluated at `ts`."""
        return self.loop.solve(y0, ts, rtol, atol, method=method, rhs=self.rhs)
