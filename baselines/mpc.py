"""Linear time-varying model predictive control of the payload with winch lag (OSQP).

Two policies share this module: ``mpc`` (observation only) and the privileged
``mpc-oracle``.

**Model.** State x = (q, q̇, T) ∈ R¹⁰ (position, velocity, applied tensions), input the
tension command u = T_cmd ∈ R⁴ held over a control step dt. Over one step with the
geometry frozen at the reference, W_k = W(q_d(t_k)) (W(q₀) for the first step), the plant

    m q̈ = W T + F_k + D_k (q̇ − v_k) − G,    Ṫ = (u − T)/τ_a

is solved exactly in T and in the mechanics driven by it: with a = e^(−dt/τ_a),
β = τ_a (1 − a)/dt and γ = 2 (τ_a dt − τ_a² (1 − a))/dt² (the step's mean tension is
β T + (1 − β) u, its second-moment weight γ; all three are 0 without lag),

    T⁺ = a T + (1 − a) u,
    q̇⁺ = q̇ + (dt/m)(W_k (β T + (1 − β) u) + F_k − G + D_k (q̇ − v_k)),
    q⁺ = q + dt q̇ + (dt²/2m)(W_k (γ T + (1 − γ) u) + F_k − G + D_k (q̇ − v_k)).

This is linear in (x, u): the only approximation is W frozen over the step at the
reference (its change with a mm of error moves the cable force by ~0.01 % of the
weight). F_k is the disturbance: for ``mpc`` the observer's d̂ (nominal plant,
initialised at the episode start from the measured tensions) held over the horizon,
D = 0; for ``mpc-oracle`` the true wind force on the reference, F_k = F_w(V_w(t_k),
v_k) with the wind V_w previewed exactly (:func:`cable_env.preview.wind_series`,
averaged over the step) plus the true F_ext, and D_k = ∂F_w/∂q̇ − c_v the aerodynamic
and viscous damping, all on the true plant (mass, area, drag coefficient, winch lag,
pulleys, bounds).

**Reference over the horizon.** ``mpc`` sees only the present reference in its
observation, so it extrapolates it with constant acceleration, q_d(t + s) = q_d +
q̇_d s + ½ q̈_d s² (the error is the reference jerk × s³/6: 0.06 mm at s = 0.1 s on the
paper's circle). ``mpc-oracle`` reads the scenario's trajectory at the true times.

**Cost.** Σ_{k=1..H} w_q ‖q_k − q_d,k‖² + w_v ‖q̇_k − q̇_d,k‖² + Σ_{k=0..H−1}
w_Δ ‖u_k − u_{k−1}‖² + w_T ‖u_k − T_ref,k‖²: position and velocity error, the rate of
the command (smoothness; u_{−1} is the last command sent) and a small pull towards
T_ref,k, the closed-form distribution (§4) of the reference wrench, which fixes the
cable redundancy (one null-space direction the tracking cost does not see). Hard
constraints T_min ≤ u_k ≤ T_max (the nominal bounds for ``mpc``, the true ones for
``mpc-oracle``); the tensions then stay in bounds too, as convex combinations.

**Solver.** One OSQP problem per robot, set up once with a fixed sparsity pattern
(explicit zeros kept); every step updates the cost vector, the equality bounds
(measured x₀, affine terms) and the values of the dynamics entries
(``update(q=..., l=..., u=..., Ax=...)``), warm-starts from the previous solution
shifted by one step, and solves. The command sent is u₀ clipped to the bounds (OSQP
satisfies them to its tolerance; the clip makes them exact). ``last_feasible`` says
whether u₀ needed clipping beyond that tolerance (the evaluator's ``clipped_fraction``
counts it as the controller's own clipping). A step whose QP OSQP does not solve to
tolerance (the iteration cap, an inaccurate or infeasible answer) still sends its
finite iterate, or T_ref,0 if there is none, and is counted per robot in
``solver_failures`` (reset with the episodes). The per-episode metrics do not carry that
count (they are one schema for every policy); read it from the policy after a rollout.

**Horizon and weights** (the defaults, equal to the tuned preset) come from a small
coordinate grid on the train split only, run by ``scripts/tune_baselines.py`` with the
objective of every other tuned preset (RMSE + 1e-5 m per N/s of tension variation):
H = 20 steps (0.2 s, four winch time constants; 10 and 15 scored worse, and longer
horizons would break the 2 ms budget), w_v = 1e4 s²/m², w_Δ = 1e-2 /N² (1e-3 and 1e-1
scored worse), w_T = 1e-3 /N²; w_q = 1e6 /m² fixes the scale (1 per mm²). The grid and
its scores are in ``baselines/tuned_gains.json``; ``mpc-oracle`` takes the same weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from baselines.observer import DisturbanceObserver
from baselines.oracle import PlantArrays, non_cable_force, read_info
from baselines.policy import decode_batch
from cable_env.sim import geometry
from cable_env.sim.allocation import distribute_tensions
from cable_env.sim.params import PlantParams

__all__ = ["MPC", "lag_coefficients"]

NX, NU = 10, 4  # state (q, q̇, T) and input (T_cmd) sizes
# The QP holds positions in mm and velocities in mm/s: with tensions in N every variable
# is of order one, which OSQP's first-order iterations need to converge in few steps.
MM = 1e3


def lag_coefficients(tau: float, dt: float) -> tuple[float, float, float]:
    """(a, β, γ) of the exactly solved winch lag over a held step (see module docstring)."""
    if tau <= 0:
        return 0.0, 0.0, 0.0
    a = math.exp(-dt / tau)
    beta = tau * (1.0 - a) / dt
    gamma = 2.0 * (tau * dt - tau * tau * (1.0 - a)) / (dt * dt)
    return a, beta, gamma


def _gain(value: Any, n: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"MPC weight {name} must be finite and non-negative, got {value!r}")
    return arr


class _Problem:
    """The QP of one robot: built once, then only updated and solved."""

    def __init__(self, horizon, weights, tension_bounds, settings) -> None:
        import osqp  # heavy optional solver: imported by the policy that needs it

        h = horizon
        self.h = h
        self.nx_all = NX * (h + 1)
        self.nz = self.nx_all + NU * h
        w_q, w_v, w_rate, w_ref = weights
        self.w = weights
        self.tmin, self.tmax = tension_bounds
        # ---- cost ½ zᵀ P z + pᵀ z (P constant: only p changes)
        diag = np.zeros(self.nz)
        for k in range(1, h + 1):
            diag[NX * k : NX * k + 3] = 2 * w_q / MM**2
            diag[NX * k + 3 : NX * k + 6] = 2 * w_v / MM**2
        ui = self.nx_all + np.arange(NU * h)
        stage = np.repeat(np.arange(h), NU)
        # rate: u_0 pays (u_0 − u_prev)², interior stages two differences, the last one.
        diag[ui] = 2 * w_ref + 2 * w_rate * np.where(stage < h - 1, 2.0, 1.0)
        rows, cols, vals = list(range(self.nz)), list(range(self.nz)), list(diag)
        off = ui[: NU * (h - 1)]
        rows += list(off)
        cols += list(off + NU)
        vals += [-2 * w_rate] * len(off)
        self.P = sp.csc_matrix((vals, (rows, cols)), shape=(self.nz, self.nz))
        # ---- constraints: x_0 = x̂; x_{k+1} − A_k x_k − B_k u_k = c_k; T_min ≤ u ≤ T_max
        r, c = [], []
        r += list(range(NX))
        c += list(range(NX))
        for k in range(h):
            row0, xk, xk1, uk = NX * (k + 1), NX * k, NX * (k + 1), self.nx_all + NU * k
            for i in range(NX):  # + x_{k+1}
                r.append(row0 + i)
                c.append(xk1 + i)
            for i in range(3):  # q rows: q (I), q̇ (dense), T (dense), u (dense)
                r += [row0 + i] * (1 + 3 + 4 + 4)
                c += [xk + i, *range(xk + 3, xk + 6), *range(xk + 6, xk + 10)]
                c += list(range(uk, uk + 4))
            for i in range(3, 6):  # q̇ rows: q̇ (dense), T (dense), u (dense)
                r += [row0 + i] * (3 + 4 + 4)
                c += [*range(xk + 3, xk + 6), *range(xk + 6, xk + 10), *range(uk, uk + 4)]
            for i in range(6, 10):  # T rows: T (diag), u (diag)
                r += [row0 + i] * 2
                c += [xk + i, uk + i - 6]
        box0 = NX * (h + 1)
        for j in range(NU * h):
            r.append(box0 + j)
            c.append(self.nx_all + j)
        self.m = box0 + NU * h
        coo_r, coo_c = np.array(r), np.array(c)
        # Place COO entries in CSC order once; every update writes values in that order.
        probe = sp.csc_matrix(
            (np.arange(1, len(r) + 1, dtype=float), (coo_r, coo_c)), shape=(self.m, self.nz)
        )
        probe.sort_indices()
        self.perm = probe.data.astype(np.int64) - 1
        self.nnz = len(r)
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.l[box0:], self.u[box0:] = self.tmin, self.tmax
        self.box0 = box0
        self.solver = osqp.OSQP()
        self._A_probe = probe
        self._settings = settings
        self._osqp_ready = False
        self.last = None
        self.solved = True  # the last solve reached OSQP_SOLVED

    def setup(self, ax: np.ndarray, p: np.ndarray) -> None:
        a = self._A_probe.copy()
        a.data = ax[self.perm]
        self.solver.setup(self.P, p, a, self.l, self.u, **self._settings)
        self._osqp_ready = True

    def solve(self, ax: np.ndarray, p: np.ndarray) -> np.ndarray:
        if not self._osqp_ready:
            self.setup(ax, p)
        else:
            self.solver.update(q=p, l=self.l, u=self.u, Ax=ax[self.perm])
        if self.last is not None:
            x = self.last
            shifted = np.concatenate(
                [x[NX : self.nx_all], x[self.nx_all - NX : self.nx_all],
                 x[self.nx_all + NU :], x[-NU:]]
            )  # fmt: skip
            self.solver.warm_start(x=shifted)
        res = self.solver.solve(raise_error=False)
        self.status = res.info.status
        # Anything but OSQP_SOLVED (1): the iteration cap, an inaccurate or infeasible
        # answer. A finite iterate is still used (it is the best the step's budget gave).
        self.solved = res.info.status_val == 1
        z = res.x
        if z is None or not np.isfinite(z).all():
            self.last = None
            return None
        self.last = z
        return z


class MPC:
    """LTV MPC over (q, q̇, T) with hard tension bounds; see the module docstring.

    Args:
        params: the nominal plant (``env.unwrapped.nominal_params``).
        dt: control step, s.
        horizon: prediction steps H.
        position_weight: w_q, 1/m².
        velocity_weight: w_v, s²/m².
        rate_weight: w_Δ on the command change per step, 1/N².
        tension_weight: w_T on the distance to the reference tensions, 1/N².
        disturbance: ``"observer"`` (``mpc``) or ``"true"`` (``mpc-oracle``: privileged).
        observer_bandwidth: c of the observer, rad/s.
        true_params: the true plant for ``"true"`` (default ``params``); ``prepare``
            overrides it per robot and brings the wind preview.
        eps: OSQP's absolute and relative tolerance.
        max_iter: OSQP's iteration cap per step.
    """

    name = "mpc"

    def __init__(
        self,
        params: PlantParams,
        dt: float,
        horizon: int = 20,
        position_weight: float | np.ndarray = 1e6,
        velocity_weight: float | np.ndarray = 1e4,
        rate_weight: float | np.ndarray = 1e-2,
        tension_weight: float | np.ndarray = 1e-3,
        disturbance: str = "observer",
        observer_bandwidth: float = 15.0,
        true_params: PlantParams | None = None,
        eps: float = 1e-5,
        max_iter: int = 400,
    ) -> None:
        if disturbance not in ("observer", "true"):
            raise ValueError(f"MPC disturbance must be 'observer' or 'true', got {disturbance!r}")
        horizon_f = float(horizon)
        if not (horizon_f.is_integer() and 2 <= horizon_f <= 200):
            raise ValueError(f"MPC horizon must be an integer in [2, 200], got {horizon!r}")
        self.params = params
        self.dt = float(dt)
        self.horizon = int(horizon_f)
        self.weights = {
            "position_weight": position_weight,
            "velocity_weight": velocity_weight,
            "rate_weight": rate_weight,
            "tension_weight": tension_weight,
        }
        for k, v in self.weights.items():
            _gain(v, 1 if np.ndim(v) == 0 else len(np.ravel(v)), k)
        self.disturbance = disturbance
        self.privileged = disturbance == "true"
        self.true_params = true_params if true_params is not None else params
        self.observer = (
            DisturbanceObserver(params, dt, observer_bandwidth)
            if disturbance == "observer"
            else None
        )
        self.settings = {
            "eps_abs": eps,
            "eps_rel": eps,
            "max_iter": int(max_iter),
            "polishing": False,
            "verbose": False,
            "warm_starting": True,
        }
        self.num_envs = 0
        self.truth: PlantArrays | None = None
        self._nominal: PlantArrays | None = None
        self.trajectories: list[Any] | None = None
        self.winds: np.ndarray | None = None  # (N, K + 1, 3) wind preview, m/s
        self.problems: list[_Problem] = []
        self.step_count = np.zeros(0, dtype=np.int64)
        self.prev_cmd = np.zeros((0, 4))
        self.last_feasible = np.zeros(0, dtype=bool)
        self.last_estimate = np.zeros((0, 3))
        self.last_command = np.zeros((0, 4))
        # per robot: steps whose QP OSQP did not solve to tolerance (iteration cap,
        # inaccurate or infeasible; a finite iterate is still used, else T_ref,0)
        self.solver_failures = np.zeros(0, dtype=np.int64)
        self._fresh = np.zeros(0, dtype=bool)

    # ------------------------------------------------------------------ protocol
    def prepare(
        self, scenario: Any, seeds: Sequence[int], plants: Sequence[PlantParams] | None = None
    ) -> None:
        """Privileged only: each robot's true plant, trajectory and wind preview."""
        if not self.privileged:
            return
        from cable_env.preview import wind_series

        winds, drawn = wind_series(scenario, seeds)
        self.winds = winds
        self.trajectories = [s.trajectory for s in drawn]
        self.truth = PlantArrays(plants if plants is not None else [s.plant for s in drawn])

    def reset(self, num_envs: int | None = None) -> None:
        if num_envs is not None:
            self.num_envs = int(num_envs)
        n = self.num_envs
        if self.observer is not None:
            self.observer.reset(n)
        self.step_count = np.zeros(n, dtype=np.int64)
        self.solver_failures = np.zeros(n, dtype=np.int64)
        self.last_feasible = np.ones(n, dtype=bool)
        self.prev_cmd = np.zeros((n, 4))
        self._fresh = np.ones(n, dtype=bool)
        self.problems = []
        # A preview belongs to the episodes it was prepared for (prepare follows reset).
        self.truth, self.trajectories, self.winds = None, None, None

    def _plant(self, n: int) -> PlantArrays:
        if self.privileged:
            if self.truth is None or len(self.truth) != n:
                self.truth = PlantArrays([self.true_params] * n)
            return self.truth
        if self._nominal is None or len(self._nominal) != n:
            self._nominal = PlantArrays([self.params] * n)
        return self._nominal

    def _build(self, n: int, plant: PlantArrays) -> None:
        w = {k: _gain(v, n, k) for k, v in self.weights.items()}
        self.problems = [
            _Problem(
                self.horizon,
                (
                    w["position_weight"][i],
                    w["velocity_weight"][i],
                    w["rate_weight"][i],
                    w["tension_weight"][i],
                ),
                (plant.tension_min[i, 0], plant.tension_max[i, 0]),
                self.settings,
            )
            for i in range(n)
        ]

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray:
        batch, single, o = decode_batch(self.name, obs)
        n = len(batch)
        if n != self.num_envs:
            self.reset(n)
        start = self._fresh.copy()
        if episode_start is not None:
            start |= np.asarray(episode_start, dtype=bool).reshape(n)
        plant = self._plant(n)
        if len(self.problems) != n:
            self._build(n, plant)
        if self.privileged:
            x = read_info(self.name, info, n)
            q, v, tens = x["q"], x["qd"], x["tensions"]
        else:
            q, v, tens = o["position"], o["velocity"], o["tensions"]
        if start.any():
            self.step_count[start] = 0
            self.prev_cmd[start] = tens[start]
            for i in np.flatnonzero(start):
                self.problems[i].last = None
            if self.observer is not None:
                d0 = self.observer.initial_estimate(
                    o["position"], o["tensions"], o["ref_acceleration"]
                )
                self.observer.restart(start, o["velocity"], d0)
            self._fresh[start] = False
        if self.observer is not None:
            d_hat = self.observer.estimate(o["velocity"])
            self.observer.update(o["position"], o["velocity"], o["tensions"])
        else:
            d_hat = non_cable_force(x["wind_force"], v, plant)
        self.last_estimate = d_hat
        cmd = self._solve(o, q, v, tens, d_hat, plant, x if self.privileged else None)
        self.prev_cmd = cmd
        self.last_command = cmd
        self.step_count += 1
        action = plant.to_action(cmd)
        return action[0] if single else action

    # ------------------------------------------------------------------ internals
    def _reference(self, o, n):
        """(q_d, q̇_d, q̈_d) at t_k, k = 0..H, each (N, H + 1, 3)."""
        h = self.horizon
        s = self.dt * np.arange(h + 1)[None, :, None]
        if self.privileged and self.trajectories is not None:
            refs = [
                traj(self.dt * (self.step_count[i] + np.arange(h + 1)))
                for i, traj in enumerate(self.trajectories)
            ]
            return tuple(np.stack([r[j] for r in refs]) for j in range(3))
        qd0 = (o["error"] + o["position"])[:, None]
        vd0, ad0 = o["ref_velocity"][:, None], o["ref_acceleration"][:, None]
        acc = np.broadcast_to(ad0, (n, h + 1, 3))
        return qd0 + vd0 * s + 0.5 * ad0 * s * s, vd0 + ad0 * s, acc

    def _wind_preview(self, x, n):
        """Mean wind velocity over each of the H steps, (N, H, 3), m/s."""
        h = self.horizon
        if self.winds is None or len(self.winds) != n:
            return np.broadcast_to(x["wind_velocity"][:, None], (n, h, 3))
        k_max = self.winds.shape[1] - 1
        out = np.empty((n, h, 3))
        for i in range(n):
            k = np.minimum(self.step_count[i] + np.arange(h + 1), k_max)
            w = self.winds[i, k]
            w = np.where(np.isfinite(w), w, self.winds[i, np.minimum(self.step_count[i], k_max)])
            out[i] = 0.5 * (w[:-1] + w[1:])
        return out

    def _solve(self, o, q, v, tens, d_hat, plant, x):
        n, h = len(q), self.horizon
        q_ref, v_ref, a_ref = self._reference(o, n)
        # geometry along the reference; the first step at the measured position
        pos = q_ref[:, :h].copy()
        pos[:, 0] = q
        w_mat = geometry.structure_matrix(pos.reshape(-1, 3), plant.plants[0]).reshape(n, h, 3, 4)
        if len(plant.groups) > 1:
            for i in range(n):
                w_mat[i] = geometry.structure_matrix(pos[i], plant.plants[i])
        m = plant.mass[:, :, None]  # (N, 1, 1)
        gravity = plant.weight[:, None, :]  # (N, 1, 3)
        lin_v = v_ref[:, :h].copy()
        lin_v[:, 0] = v
        if self.privileged:
            wind = self._wind_preview(x, n)
            rel = wind - lin_v
            speed = np.linalg.norm(rel, axis=2, keepdims=True)
            kd = plant.drag_gain[:, :, None]
            # the true plant's force: drag on the relative airspeed, the extra force and
            # the viscous damping −c·v (the same law as oracle's and the env's)
            force = kd * speed * rel + plant.extra_force[:, None, :]
            force = force - plant.damping[:, :, None] * lin_v
            eye = np.eye(3)
            with np.errstate(invalid="ignore", divide="ignore"):
                outer = np.where(
                    speed[..., None] > 0,
                    rel[..., :, None] * rel[..., None, :] / speed[..., None],
                    0.0,
                )
            damp = -kd[..., None] * (speed[..., None] * eye + outer)
            damp -= plant.damping[:, :, None, None] * eye
        else:
            force = np.broadcast_to(d_hat[:, None, :], (n, h, 3))
            damp = np.zeros((n, h, 3, 3))
        # affine part of the acceleration: (F_k − G − D_k v_k)/m
        affine = (force - gravity - np.einsum("nkij,nkj->nki", damp, lin_v)) / m
        # reference tensions: allocation of the reference wrench m q̈_d + G − F
        f_ref = (
            m * a_ref[:, :h]
            + gravity
            - force
            - np.einsum("nkij,nkj->nki", damp, v_ref[:, :h] - lin_v)
        )
        t_ref = np.empty((n, h, 4))
        feasible0 = np.ones(n, dtype=bool)
        for g in plant.groups:
            alloc = distribute_tensions(
                pos[g].reshape(-1, 3), f_ref[g].reshape(-1, 3), plant.plants[g[0]]
            )
            t_ref[g] = alloc.tensions.reshape(len(g), h, 4)
            feasible0[g] = alloc.feasible.reshape(len(g), h)[:, 0]
        cmd = np.empty((n, 4))
        # last_feasible: MPC's own command needed no clipping beyond OSQP's tolerance on
        # the box constraints (10 × eps_abs + eps_rel · T_max, N; an active bound is met
        # to that tolerance, not clipped). The reference allocation's clipping is not the
        # controller's: it only matters when the QP fails and T_ref,0 is sent instead.
        eps = self.settings["eps_abs"], self.settings["eps_rel"]
        feasible = np.ones(n, dtype=bool)
        for i in range(n):
            lo, hi = plant.tension_min[i, 0], plant.tension_max[i, 0]
            z = self._solve_one(
                i, q[i], v[i], tens[i], q_ref[i], v_ref[i], w_mat[i], damp[i], affine[i],
                t_ref[i], plant.mass[i, 0], plant.tau[i, 0],
            )  # fmt: skip
            if z is None or not self.problems[i].solved:
                self.solver_failures[i] += 1
            if z is None:
                z = t_ref[i, 0]
                feasible[i] = feasible0[i]
            else:
                tol = 10.0 * (eps[0] + eps[1] * hi)
                feasible[i] = bool(np.all(z >= lo - tol) and np.all(z <= hi + tol))
            cmd[i] = np.clip(z, lo, hi)
        self.last_feasible = feasible
        return cmd

    def _solve_one(self, i, q, v, tens, q_ref, v_ref, w_mat, damp, affine, t_ref, m, tau):
        """Solve robot i's QP in deviations from the reference; return u₀ (or None)."""
        pb = self.problems[i]
        h, dt = self.horizon, self.dt
        a, beta, gamma = lag_coefficients(tau, dt)
        w_rate = pb.w[2]
        # dynamics values in the COO order of _Problem (per stage, rows q, q̇, T)
        vals = np.empty((h, NX + 3 * 12 + 3 * 11 + 4 * 2))
        half = 0.5 * dt * dt / m
        mv = np.eye(3)[None] + dt * damp / m  # ∂q̇⁺/∂q̇
        mq = dt * np.eye(3)[None] + half * damp  # ∂q⁺/∂q̇
        # q and q̇ rows in mm and mm/s: the tension columns scale by MM
        wq_t, wq_u = -MM * half * gamma * w_mat, -MM * half * (1 - gamma) * w_mat
        wv_t, wv_u = -MM * (dt / m) * beta * w_mat, -MM * (dt / m) * (1 - beta) * w_mat
        vals[:, :NX] = 1.0
        col = NX
        for r in range(3):
            vals[:, col] = -1.0
            vals[:, col + 1 : col + 4] = -mq[:, r]
            vals[:, col + 4 : col + 8] = wq_t[:, r]
            vals[:, col + 8 : col + 12] = wq_u[:, r]
            col += 12
        for r in range(3):
            vals[:, col : col + 3] = -mv[:, r]
            vals[:, col + 3 : col + 7] = wv_t[:, r]
            vals[:, col + 7 : col + 11] = wv_u[:, r]
            col += 11
        for _ in range(4):
            vals[:, col] = -a
            vals[:, col + 1] = -(1 - a)
            col += 2
        ax = np.concatenate([np.ones(NX), vals.reshape(-1), np.ones(NU * h)])
        # Deviations δx = x − (q_d, q̇_d, T_ref), δu = u − T_ref keep every variable small,
        # so OSQP's relative tolerance bounds the model error in µm, not in mm. The
        # affine term of stage k is the model's step from the reference minus the next
        # reference point (zero for a dynamically consistent reference).
        acc = np.einsum("kij,kj->ki", w_mat, t_ref) / m + affine
        acc += np.einsum("kij,kj->ki", damp, v_ref[:h]) / m
        c = np.zeros((h, NX))
        c[:, 0:3] = MM * (q_ref[:h] + dt * v_ref[:h] + 0.5 * dt * dt * acc - q_ref[1:])
        c[:, 3:6] = MM * (v_ref[:h] + dt * acc - v_ref[1:])
        c[:-1, 6:10] = t_ref[:-1] - t_ref[1:]
        x0 = np.concatenate([MM * (q - q_ref[0]), MM * (v - v_ref[0]), tens - t_ref[0]])
        pb.l[:NX] = pb.u[:NX] = x0
        pb.l[NX : pb.box0] = pb.u[NX : pb.box0] = c.reshape(-1)
        pb.l[pb.box0 :] = (pb.tmin - t_ref).reshape(-1)
        pb.u[pb.box0 :] = (pb.tmax - t_ref).reshape(-1)
        # cost vector: only the command-rate term has a linear part in deviations
        p = np.zeros(pb.nz)
        us = p[pb.nx_all :].reshape(h, NU)
        us[0] += 2 * w_rate * (t_ref[0] - self.prev_cmd[i])
        step = t_ref[1:] - t_ref[:-1]
        us[1:] += 2 * w_rate * step
        us[:-1] -= 2 * w_rate * step
        z = pb.solve(ax, p)
        return None if z is None else t_ref[0] + z[pb.nx_all : pb.nx_all + NU]
