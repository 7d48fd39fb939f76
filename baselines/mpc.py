"""Linear time-varying model predictive control of the payload with winch lag (DAQP).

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
D = 0, with x₀ and the observer's inputs from the state estimate below; for
``mpc-oracle`` the true wind force on the reference, F_k = F_w(V_w(t_k),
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

**Condensed QP, solved over the batch.** The prediction is written in deviations from
the reference (δx = x − (q_d, q̇_d, T_ref), δu = u − T_ref; mm, mm/s and N, so every
variable is of order one) and condensed onto the inputs: x_k = Γ_k δU + f_k
(:mod:`baselines.condensing`), which leaves a dense QP in the 4H commands with box
constraints only,

    min ½ δUᵀ (Σ Γ_kᵀ Q Γ_k + R) δU + (Σ Γ_kᵀ Q f_k + r)ᵀ δU,  T_min − T_ref ≤ δU ≤ T_max − T_ref,

the same QP as the sparse one in (x, u) (R, the rate and reference-tension weights, is
built once per batch). One compiled call, parallel over the robots, does every step's
arithmetic: the structure matrices and the reference allocation along the horizon, the
stages, and the QP's unconstrained minimiser, by the Riccati recursion of the stages
(:mod:`baselines.riccati`: O(H), no condensing). Where that minimiser lies inside the
box it is the QP's solution (the KKT conditions hold with every multiplier zero), and it
is sent; only the other robots' QPs are condensed, and they go to a library
solver (:mod:`baselines.box_qp`; ``solver="daqp"`` by default, the fastest of the
candidates compared in ``docs/mpc.md``; ``"proxqp"``, ``"piqp"`` and ``"osqp"``, one
block-diagonal problem over the batch, give the same answer to tolerance), warm-started
from the previous plan shifted by one stage (DAQP: its active set).
``unconstrained_steps`` counts, per robot, the steps that needed no solver call; a
robot the evaluator holds (its episode has ended, ``hold``) is skipped. The
command sent is u₀ clipped to the bounds (the solver meets them to its tolerance; the
clip makes them exact). ``last_feasible`` says whether u₀ needed clipping beyond that
tolerance (the evaluator's ``clipped_fraction`` counts it as the controller's own
clipping). A step whose QP the solver does not solve to tolerance (the iteration cap,
an infeasible answer) still sends its finite iterate, or T_ref,0 if there is none, and
is counted per robot in ``solver_failures`` (reset with the episodes). The per-episode
metrics do not carry that count (they are one schema for every policy); read it from
the policy after a rollout. ``last_prediction`` is the plan's x₁ (deviations),
``last_plan`` the planned commands.

**State estimate** (``mpc`` only; ``estimator="kalman"``). Raw noisy samples fed to a
high-gain MPC become tension chattering, so ``mpc`` uses the Kalman estimate of
position and velocity of :class:`baselines.estimator.KalmanFilter`. Its input is the
tension model's acceleration (W(q̂) T̃ + d̂ − G)/m (nominal mass, measured tensions, the
observer's d̂), and its measurement noise is estimated online: with clean sensors the
estimate is the measurement (every noise-free row keeps its numbers), with noisy ones
the filter settles to the steady-state gain. The observer reads the same estimate.
σ_a = 1.25 m/s² (``accel_std``) was chosen on train-split winds with the
``sensor-noise`` sensor block added (``docs/mpc.md``). ``mpc-oracle`` reads the true
state: there is nothing to estimate, and it keeps no filter.

**Horizon and weights** (the defaults, equal to the tuned preset) come from a small
coordinate grid on the train split only, run by ``scripts/tune_baselines.py`` with the
objective of every other tuned preset (RMSE + 1e-5 m per N/s of tension variation):
H = 20 steps (0.2 s, four winch time constants; 10 and 15 scored worse, and longer
horizons would have broken the 2 ms budget of the first, OSQP, implementation),
w_v = 1e4 s²/m², w_Δ = 1e-2 /N² (1e-3 and 1e-1 scored worse), w_T = 1e-3 /N²;
w_q = 1e6 /m² fixes the scale (1 per mm²). The grid and its scores are in
``baselines/tuned_gains.json``; ``mpc-oracle`` takes the same weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit, prange

from baselines.condensing import condense_into
from baselines.estimator import KalmanFilter
from baselines.observer import DisturbanceObserver
from baselines.oracle import PlantArrays, non_cable_force, read_info
from baselines.policy import decode_batch
from baselines.riccati import NU, NX, lq_minimiser
from cable_env.sim.allocation import WORK_SIZE, allocate_one
from cable_env.sim.layout import P_PULLEYS
from cable_env.sim.params import PlantParams

__all__ = ["MPC", "lag_coefficients"]

# The QP holds positions in mm and velocities in mm/s: with tensions in N every variable
# is of order one: a well-conditioned condensed Hessian, and few iterations for the
# first-order solvers (OSQP, ProxQP).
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
        eps: the solver's tolerance (ProxQP, PIQP, OSQP; DAQP, an active-set method,
            solves to its own fixed tolerances).
        max_iter: the solver's iteration cap per step.
        solver: the QP solver, a name of :data:`baselines.box_qp.SOLVERS`.
        estimator: ``"kalman"`` (the state estimate above) or ``"none"`` (raw samples).
        accel_std: σ_a of the Kalman filter, m/s².
        check_unconstrained: try each QP's unconstrained minimiser first and call the
            solver only where it leaves the box (the same solution; False sends every
            QP to the solver, to time or compare solvers).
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
        solver: str = "daqp",
        estimator: str = "kalman",
        accel_std: float = 1.25,
        check_unconstrained: bool = True,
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
        if estimator not in ("kalman", "none"):
            raise ValueError(f"MPC estimator must be 'kalman' or 'none', got {estimator!r}")
        # The privileged reference reads the true state: there is nothing to estimate.
        self.kalman = (
            KalmanFilter(self.dt, accel_std)
            if estimator == "kalman" and not self.privileged
            else None
        )
        self.last_state = (np.zeros((0, 3)), np.zeros((0, 3)))
        from baselines.box_qp import SOLVERS

        if solver not in SOLVERS:
            raise ValueError(f"MPC solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        self.solver = solver
        self.check_unconstrained = bool(check_unconstrained)
        self.settings = {"eps": float(eps), "max_iter": int(max_iter)}
        self.num_envs = 0
        self.truth: PlantArrays | None = None
        self._nominal: PlantArrays | None = None
        self.trajectories: list[Any] | None = None
        self.winds: np.ndarray | None = None  # (N, K + 1, 3) wind preview, m/s
        self.qp = None  # the batched QP solver (baselines.box_qp), built per batch
        self._built_for: PlantArrays | None = None
        self.last_plan = np.zeros((0, 0, 4))
        self.last_prediction = np.zeros((0, NX))
        self.step_count = np.zeros(0, dtype=np.int64)
        self.prev_cmd = np.zeros((0, 4))
        self.last_feasible = np.zeros(0, dtype=bool)
        self.last_estimate = np.zeros((0, 3))
        self.last_command = np.zeros((0, 4))
        # per robot: steps whose QP the solver did not solve to tolerance (iteration cap,
        # inaccurate or infeasible; a finite iterate is still used, else T_ref,0)
        self.solver_failures = np.zeros(0, dtype=np.int64)
        # per robot: steps whose unconstrained minimiser met the bounds (no solver call)
        self.unconstrained_steps = np.zeros(0, dtype=np.int64)
        self._fresh = np.zeros(0, dtype=bool)
        self._held = np.zeros(0, dtype=bool)  # robots the evaluator holds (see hold)
        self._work: tuple | None = None  # the QP's arrays, reused from step to step
        self._refs: tuple | None = None  # privileged: (q_d, q̇_d, q̈_d) per robot and step
        self._scratch: tuple | None = None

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
        # each robot's reference at every step time its horizons reach, read by index
        times = self.dt * np.arange(winds.shape[1] + self.horizon)
        refs = [traj(times) for traj in self.trajectories]
        self._refs = tuple(np.stack([r[j] for r in refs]) for j in range(3))

    def reset(self, num_envs: int | None = None) -> None:
        if num_envs is not None:
            self.num_envs = int(num_envs)
        n = self.num_envs
        if self.observer is not None:
            self.observer.reset(n)
        if self.kalman is not None:
            self.kalman.reset(n)
        self.step_count = np.zeros(n, dtype=np.int64)
        self.solver_failures = np.zeros(n, dtype=np.int64)
        self.unconstrained_steps = np.zeros(n, dtype=np.int64)
        self.last_feasible = np.ones(n, dtype=bool)
        self.prev_cmd = np.zeros((n, 4))
        self._fresh = np.ones(n, dtype=bool)
        self._held = np.zeros(n, dtype=bool)
        self.qp, self._built_for = None, None
        # A preview belongs to the episodes it was prepared for (prepare follows reset).
        self.truth, self.trajectories, self.winds, self._refs = None, None, None, None

    def hold(self, ended: np.ndarray) -> None:
        """The robots whose episode has ended (the evaluator discards their actions): their
        QPs are skipped until an episode start."""
        ended = np.asarray(ended, dtype=bool).reshape(-1)
        if len(ended) == self.num_envs:  # another batch size: predict resets the batch
            self._held = ended.copy()

    def _plant(self, n: int) -> PlantArrays:
        if self.privileged:
            if self.truth is None or len(self.truth) != n:
                self.truth = PlantArrays([self.true_params] * n)
            return self.truth
        if self._nominal is None or len(self._nominal) != n:
            self._nominal = PlantArrays([self.params] * n)
        return self._nominal

    def _build(self, n: int, plant: PlantArrays) -> None:
        """The parts of the QP that do not change within an episode: weights, R, solver."""
        from baselines.box_qp import SOLVERS

        h = self.horizon
        w = {k: _gain(v, n, k) for k, v in self.weights.items()}
        # state weight on x_1..x_H in the QP's units (mm, mm/s, N): ½ xᵀ Q x
        self._q = np.zeros((n, NX))
        self._q[:, 0:3] = 2 * w["position_weight"][:, None] / MM**2
        self._q[:, 3:6] = 2 * w["velocity_weight"][:, None] / MM**2
        # input weight: rate (u_0 − u_prev)², interior stages two differences, the last one;
        # and the pull towards T_ref. ½ Uᵀ R U with R tridiagonal by stage.
        stage = np.repeat(np.arange(h), NU)
        twice = np.where(stage < h - 1, 2.0, 1.0)
        eye = np.eye(NU * h)
        off = np.eye(NU * h, k=NU) + np.eye(NU * h, k=-NU)
        rate, ref = w["rate_weight"][:, None, None], w["tension_weight"][:, None, None]
        self._r = 2 * ref * eye + 2 * rate * (twice * eye - off)
        self._w_rate = w["rate_weight"][:, None, None]
        self._w_ref = w["tension_weight"]
        self._lag = np.array([lag_coefficients(t, self.dt) for t in plant.tau[:, 0]])  # (N, 3)
        eps, max_iter = self.settings["eps"], self.settings["max_iter"]
        self.qp = SOLVERS[self.solver](n, NU * h, NU, eps, max_iter)
        self._built_for = plant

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
        if self.qp is None or self._built_for is not plant:
            self._build(n, plant)
        self._held &= ~start
        if self.kalman is not None and start.any():
            self.kalman.restart(start)
        if self.privileged:
            x = read_info(self.name, info, n)
            # C arrays, as the estimate's: one compiled kernel serves both rows
            q, v, tens = (np.ascontiguousarray(x[k]) for k in ("q", "qd", "tensions"))
        elif self.kalman is not None:
            q, v = self.kalman.correct(o["position"], o["velocity"])
            tens = o["tensions"]
        else:
            q, v, tens = o["position"], o["velocity"], o["tensions"]
        self.last_state = q, v
        if start.any():
            self.step_count[start] = 0
            self.prev_cmd[start] = tens[start]
            self.qp.forget(start)
            if self.observer is not None:
                d0 = self.observer.initial_estimate(q, tens, o["ref_acceleration"])
                self.observer.restart(start, v, d0)
            self._fresh[start] = False
        if self.observer is not None:
            d_hat = self.observer.estimate(v)
        else:
            d_hat = non_cable_force(x["wind_force"], v, plant)
        self.last_estimate = d_hat
        cmd = self._solve(o, q, v, tens, d_hat, plant, x if self.privileged else None)
        if self.observer is not None:
            # τ = W(q) T with the kernel's W at the same q
            cable = np.einsum("nij,nj->ni", self._w0, tens)
            self.observer.update(q, v, tens, cable_force=cable)
            if self.kalman is not None:
                # the tension model's acceleration over the coming step, the filter's input
                self.kalman.predict((cable + d_hat - plant.weight) / plant.mass)
        self.prev_cmd = cmd
        self.last_command = cmd
        self.step_count += 1
        action = plant.to_action(cmd)
        return action[0] if single else action

    # ------------------------------------------------------------------ internals
    def _reference(self, o, n):
        """Where the kernel reads the reference of the horizon's times t_k, k = 0..H:
        (extrapolate, offset, q_d, q̇_d, q̈_d). With ``extrapolate`` each array is (N, 1, 3),
        the present reference, extended with constant acceleration; otherwise (N, K, 3)
        series read from index ``offset`` on (the privileged reference at the true
        times)."""
        h = self.horizon
        refs, trajectories = self._refs, self.trajectories
        # the precomputed series, if they are this batch's and reach the horizon's end
        fits = refs is not None and len(refs[0]) == n
        if self.privileged and fits and self.step_count.max() + h < len(refs[0][0]):
            return False, self.step_count, *refs
        if self.privileged and trajectories is not None and len(trajectories) == n:
            refs = [
                traj(self.dt * (self.step_count[i] + np.arange(h + 1)))
                for i, traj in enumerate(trajectories)
            ]
            series = (np.ascontiguousarray(np.stack([r[j] for r in refs])) for j in range(3))
            return False, np.zeros(n, dtype=np.int64), *series
        qd0 = (o["error"] + o["position"])[:, None]
        # C arrays, as the privileged reference's: one compiled kernel serves both rows
        now = (np.ascontiguousarray(x) for x in (o["ref_velocity"], o["ref_acceleration"]))
        return True, self.step_count, qd0, *(x[:, None] for x in now)

    def _wind_preview(self, x, n):
        """Mean wind velocity over each of the H steps, (N, H, 3), m/s."""
        h = self.horizon
        if self.winds is None or len(self.winds) != n:
            return np.broadcast_to(x["wind_velocity"][:, None], (n, h, 3))
        k_max = self.winds.shape[1] - 1
        rows = np.arange(n)[:, None]
        k = np.minimum(self.step_count[:, None] + np.arange(h + 1), k_max)
        w = self.winds[rows, k]  # (N, H + 1, 3); NaN past a shorter episode's end
        now = self.winds[np.arange(n), np.minimum(self.step_count, k_max)][:, None]
        w = np.where(np.isfinite(w), w, now)
        return 0.5 * (w[:, :-1] + w[:, 1:])

    def _solve(self, o, q, v, tens, d_hat, plant, x):
        n, h = len(q), self.horizon
        # the disturbance over the horizon: d̂ held, or the true wind previewed
        wind = self._wind_preview(x, n) if self.privileged else self._terms(n)[3]
        z, solved, free, t_ref, feasible0 = self._qp(
            q, v, tens, self._reference(o, n), wind, d_hat, plant
        )
        self.last_plan = z.reshape(n, h, NU) + t_ref  # the planned commands, N
        self.last_prediction = free + np.einsum("nij,nj->ni", self._b0, z[:, :NU])
        cmd = self.last_plan[:, 0]
        failed = np.isnan(cmd[:, 0])
        self.solver_failures += ~solved | failed
        # last_feasible: MPC's own command needed no clipping beyond the solver's tolerance
        # on the box constraints (an active bound is met to that tolerance, not clipped).
        # The reference allocation's clipping is not the controller's: it only matters
        # when the QP fails and T_ref,0 is sent instead.
        lo, hi = plant.tension_min, plant.tension_max
        tol = self.qp.bound_tol * np.maximum(1.0, hi)
        feasible = np.all((cmd >= lo - tol) & (cmd <= hi + tol), axis=1)
        if failed.any():
            cmd[failed] = t_ref[failed, 0]
            feasible[failed] = feasible0[failed]
        self.last_feasible = feasible
        return np.clip(cmd, lo, hi)

    def _qp(self, q, v, tens, reference, wind, d_hat, plant):
        """The QP of every robot, and its solution: (z, solved, free, T_ref, feasible
        T_ref,0), views of arrays the next call reuses.

        One parallel compiled call builds the reference along the horizon (from
        ``reference``, what :meth:`_reference` returns), takes the disturbance along it
        (F_k and D_k: ``d_hat`` held, or for ``mpc-oracle`` the true plant's wind force on
        the linearisation velocity ``lin_v`` in the previewed ``wind``; ``lin_v`` is the
        reference velocity, the measured one at k = 0), the structure matrices along
        ``pos`` (the reference positions, the measured one at k = 0) and the reference
        tensions (the §4 allocation of the
        reference wrench m q̈_d + G − F_k − D_k (q̇_d − lin_v)), builds the stages in
        deviations from the reference (δx = x − (q_d, q̇_d, T_ref), δu = u − T_ref: mm,
        mm/s and N keep every variable small; the affine term of stage k is the model's
        step from the reference minus the next reference point, zero for a dynamically
        consistent reference) and finds their unconstrained minimiser by the Riccati
        recursion (:mod:`baselines.riccati`); only the robots whose minimiser leaves the
        box get the condensed QP (the input weights added), and the solver. ``free`` is
        x_1 with δu_0 = 0. ``self._w0`` and ``self._b0`` keep W and B of the first stage.
        """
        n, h = len(q), self.horizon
        size = NU * h
        if self._work is None or self._work[0].shape[0] != n:
            self._work = (
                np.zeros((n, h, NX, NX)), np.zeros((n, h, NX, NU)), np.zeros((n, h, NX)),
                np.empty((n, size, size)), np.empty((n, size)), np.empty((n, NX)),
                np.empty((n, size)), np.zeros(n, dtype=np.bool_), np.empty((n, h, 3, 4)),
                np.empty((n, h, NU)), np.zeros(n, dtype=np.bool_), np.empty((n, NX)),
                np.empty((n, size)), np.empty((n, size)), np.empty((n, h + 1, 3)),
                np.empty((n, h + 1, 3)), np.empty((n, h + 1, 3)), np.empty((n, h, 3)),
                np.empty((n, h, 3)),
            )  # fmt: skip
        work = self._work
        a_mat, b_mat, c, hess, grad, free, z, inside, w_mat, t_ref, feasible0 = work[:11]
        x0, lo_d, hi_d, q_ref, v_ref, a_ref, pos, lin_v = work[11:]
        damp, affine, f_ref, _ = self._terms(n)
        extrapolate, offset, src_q, src_v, src_a = reference
        # OSQP solves the batch as one problem: every robot's QP, held or not
        batch_solver = self.solver == "osqp"
        active = ~self._held if not batch_solver else np.ones(n, dtype=bool)
        _qp_kernel(
            extrapolate, offset, src_q, src_v, src_a, pos, lin_v, plant.rows,
            plant.tension_min[:, 0], plant.tension_max[:, 0], self.privileged,
            wind, d_hat, plant.drag_gain[:, 0], plant.damping[:, 0], plant.extra_force,
            plant.weight[:, 2], q_ref, v_ref, a_ref, q, v, tens,
            plant.mass[:, 0], self._lag, self.dt, self._q, self._r, self._w_rate[:, 0, 0],
            self._w_ref, self.prev_cmd, self.check_unconstrained, active, batch_solver,
            damp, affine, f_ref, w_mat, t_ref, feasible0, a_mat, b_mat, c, x0, hess, grad,
            free, lo_d, hi_d, z, inside,
        )  # fmt: skip
        self._w0, self._b0 = w_mat[:, 0].copy(), b_mat[:, 0].copy()
        solved = np.ones(n, dtype=bool)
        self.qp.accept(inside, z)
        rest = np.flatnonzero(~inside & active)
        if len(rest):
            z[rest], solved[rest] = self.qp.solve(hess, grad, lo_d, hi_d, rest)
        self.unconstrained_steps += inside
        return z, solved, free, t_ref, feasible0

    def _terms(self, n):
        """Scratch for the kernel's D_k (N, H, 3, 3), affine term and reference wrench, and
        the zero wind preview that ``mpc`` passes (its kernel reads d̂ instead)."""
        if self._scratch is None or self._scratch[0].shape[0] != n:
            h = self.horizon
            self._scratch = (
                np.zeros((n, h, 3, 3)), np.empty((n, h, 3)), np.empty((n, h, 3)),
                np.zeros((n, h, 3)),
            )  # fmt: skip
        return self._scratch


@njit(cache=True, parallel=True)
def _qp_kernel(extrapolate, offset, src_q, src_v, src_a, pos, lin_v, rows, tmin, tmax, privileged,
               wind, d_hat, kd, c_v, f_ext, weight,
               q_ref, v_ref, a_ref, q, v, tens, mass, lag, dt, qdiag, r, w_rate, w_ref, prev_cmd,
               try_free, active, mirror_all, damp, affine, f_ref, w_mat, t_ref, feasible0,
               a_mat, b_mat, c, x0, hess, grad, free, lo, hi, z, inside):  # fmt: skip
    """Per robot: the disturbance terms, W and T_ref along the horizon, the stages, the
    unconstrained minimiser, and where it leaves the box the condensed QP with its input
    weights (see ``MPC._qp``).

    The reference q_d, q̇_d, q̈_d at t_k (k = 0..H, into ``q_ref``, ``v_ref``, ``a_ref``)
    comes from ``src_q``, ``src_v``, ``src_a``: with ``extrapolate`` their one row, the
    present reference, extended with constant acceleration; otherwise their rows from
    ``offset`` on. ``pos`` and ``lin_v`` are the reference positions and velocities with
    the measured ones at k = 0: the geometry's and the damping's linearisation points.
    F_k is d̂ held (D_k = 0), or with ``privileged`` the true plant's non-cable force on
    the relative airspeed V_w − v_k, F_k = k_d |V_w − v_k| (V_w − v_k) + F_ext − c_v v_k,
    and its damping D_k = ∂F_k/∂v = −k_d (|r| I + r rᵀ/|r|) − c_v I (r = V_w − v_k).
    The input weights: ½ δUᵀ R δU plus the rate's linear term, 2 w_Δ (T_ref,0 − u_prev)
    on u_0 and 2 w_Δ (T_ref,k − T_ref,k−1) on u_k minus the same on u_{k−1} (the rate
    cost of the reference tensions' own steps). ``inside`` says whether the minimiser
    lies in [lo, hi] (and is then the QP's solution, ``z``); False for every robot unless
    ``try_free``. ``hess`` and ``grad`` are written for the other robots (for every robot
    with ``mirror_all``, the batch solver's case) and are stale for these. A robot not
    ``active`` (held by the evaluator: its action is discarded) is skipped, with z = 0
    and ``inside`` False; W at its measured position is still written (``w_mat[:, 0]``:
    the observer's and the filter's τ = W T).
    """
    n, h = pos.shape[0], pos.shape[1]
    size = NU * h
    for i in prange(n):
        p = rows[i]
        # W at the measured position (the first stage's, and the observer's and the
        # filter's): held robots too
        _structure_into(p, q[i, 0], q[i, 1], q[i, 2], w_mat[i, 0])
        if not active[i]:
            inside[i] = False
            z[i, :] = 0.0
            continue
        for k in range(h + 1):  # the reference at t_k
            for a in range(3):
                if extrapolate:
                    s = dt * k
                    qd, vd, ad = src_q[i, 0, a], src_v[i, 0, a], src_a[i, 0, a]
                    q_ref[i, k, a] = qd + vd * s + 0.5 * ad * s * s
                    v_ref[i, k, a] = vd + ad * s
                    a_ref[i, k, a] = ad
                else:
                    q_ref[i, k, a] = src_q[i, offset[i] + k, a]
                    v_ref[i, k, a] = src_v[i, offset[i] + k, a]
                    a_ref[i, k, a] = src_a[i, offset[i] + k, a]
                if k < h:
                    pos[i, k, a] = q_ref[i, k, a] if k > 0 else q[i, a]
                    lin_v[i, k, a] = v_ref[i, k, a] if k > 0 else v[i, a]
        m = mass[i]
        work = np.empty(WORK_SIZE)
        force = np.empty(3)
        for k in range(h):
            if privileged:
                r0 = wind[i, k, 0] - lin_v[i, k, 0]
                r1 = wind[i, k, 1] - lin_v[i, k, 1]
                r2 = wind[i, k, 2] - lin_v[i, k, 2]
                speed = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                rel = (r0, r1, r2)
                for a in range(3):
                    force[a] = kd[i] * speed * rel[a] + f_ext[i, a] - c_v[i] * lin_v[i, k, a]
                    for b in range(3):
                        outer = rel[a] * rel[b] / speed if speed > 0 else 0.0
                        diag = speed if a == b else 0.0
                        damp[i, k, a, b] = -kd[i] * (diag + outer) - (c_v[i] if a == b else 0.0)
            else:
                for a in range(3):
                    force[a] = d_hat[i, a]
            for a in range(3):
                g = weight[i] if a == 2 else 0.0
                dv, dref = 0.0, 0.0
                for b in range(3):
                    dv += damp[i, k, a, b] * lin_v[i, k, b]
                    dref += damp[i, k, a, b] * (v_ref[i, k, b] - lin_v[i, k, b])
                affine[i, k, a] = (force[a] - g - dv) / m
                f_ref[i, k, a] = m * a_ref[i, k, a] + g - force[a] - dref
        for k in range(h):
            x, y, zz = pos[i, k, 0], pos[i, k, 1], pos[i, k, 2]
            if k > 0:  # stage 0's W, at pos[i, 0] = q[i], is written above
                _structure_into(p, x, y, zz, w_mat[i, k])
            ok_k, _ = allocate_one(
                p, x, y, zz, f_ref[i, k, 0], f_ref[i, k, 1], f_ref[i, k, 2], tmin[i], tmax[i],
                t_ref[i, k], work,
            )  # fmt: skip
            if k == 0:
                feasible0[i] = ok_k
            for j in range(NU):
                lo[i, NU * k + j] = tmin[i] - t_ref[i, k, j]
                hi[i, NU * k + j] = tmax[i] - t_ref[i, k, j]
        for j in range(3):
            x0[i, j] = MM * (q[i, j] - q_ref[i, 0, j])
            x0[i, 3 + j] = MM * (v[i, j] - v_ref[i, 0, j])
        for j in range(NU):
            x0[i, 6 + j] = tens[i, j] - t_ref[i, 0, j]
        _stage_one(i, w_mat, damp, t_ref, affine, q_ref, v_ref, mass, lag, dt, a_mat, b_mat, c)
        for j in range(NX):  # x_1 without input, for last_prediction
            acc = c[i, 0, j]
            for k in range(NX):
                acc += a_mat[i, 0, j, k] * x0[i, k]
            free[i, j] = acc
        ok = False
        if try_free:
            ok = lq_minimiser(
                a_mat[i], b_mat[i], c[i], x0[i], qdiag[i], t_ref[i], prev_cmd[i], w_rate[i],
                w_ref[i], z[i],
            )  # fmt: skip
        if ok:
            for j in range(size):
                if not (lo[i, j] <= z[i, j] <= hi[i, j]):
                    ok = False
                    break
        inside[i] = ok
        if ok and not mirror_all:
            continue
        # the condensed QP, for the solver
        traj = np.empty((h + 1, NX))
        condense_into(a_mat[i], b_mat[i], c[i], x0[i], qdiag[i], hess[i], grad[i], traj, False)
        for j in range(size):
            for k in range(j + 1):
                hess[i, j, k] += r[i, j, k]
        w2 = 2.0 * w_rate[i]
        for j in range(NU):
            grad[i, j] += w2 * (t_ref[i, 0, j] - prev_cmd[i, j])
            for k in range(1, h):
                step = w2 * (t_ref[i, k, j] - t_ref[i, k - 1, j])
                grad[i, NU * k + j] += step
                grad[i, NU * (k - 1) + j] -= step
        for j in range(size):
            for k in range(j):
                hess[i, k, j] = hess[i, j, k]


@njit(cache=True, inline="always")
def _structure_into(p, x, y, z, out):
    """W (3 × 4, unit cable vectors to the pulleys of plant row ``p``) at (x, y, z)."""
    for j in range(4):
        dx = p[P_PULLEYS + 3 * j] - x
        dy = p[P_PULLEYS + 3 * j + 1] - y
        dz = p[P_PULLEYS + 3 * j + 2] - z
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        out[0, j] = dx * inv
        out[1, j] = dy * inv
        out[2, j] = dz * inv


@njit(cache=True)
def _stage_one(i, w_mat, damp, t_ref, affine, q_ref, v_ref, mass, lag, dt, a_mat, b_mat, c):
    """A_k, B_k and c_k of robot ``i`` at every stage, in place (see ``MPC._qp``).

    Rows q (mm), q̇ (mm/s), T (N); with h = dt²/2m:
    A = [[I, dt I + h D, MM h γ W], [0, I + (dt/m) D, MM (dt/m) β W], [0, 0, a I]],
    B = [[MM h (1 − γ) W], [MM (dt/m)(1 − β) W], [(1 − a) I]], and c the model's step
    from the reference (acceleration (W T_ref + D q̇_d)/m + affine) minus the next
    reference point.
    """
    h = w_mat.shape[1]
    m = mass[i]
    a, beta, gamma = lag[i, 0], lag[i, 1], lag[i, 2]
    half = 0.5 * dt * dt / m
    for k in range(h):
        for r in range(3):
            a_mat[i, k, r, r] = 1.0
            acc = affine[i, k, r]
            for j in range(3):
                d = damp[i, k, r, j]
                a_mat[i, k, r, 3 + j] = half * d + (dt if r == j else 0.0)
                a_mat[i, k, 3 + r, 3 + j] = dt * d / m + (1.0 if r == j else 0.0)
                acc += d * v_ref[i, k, j] / m
            for j in range(4):
                wq, wv = MM * half * w_mat[i, k, r, j], MM * dt / m * w_mat[i, k, r, j]
                a_mat[i, k, r, 6 + j] = gamma * wq
                a_mat[i, k, 3 + r, 6 + j] = beta * wv
                b_mat[i, k, r, j] = (1.0 - gamma) * wq
                b_mat[i, k, 3 + r, j] = (1.0 - beta) * wv
                acc += w_mat[i, k, r, j] * t_ref[i, k, j] / m
            qr, vr = q_ref[i, k, r], v_ref[i, k, r]
            c[i, k, r] = MM * (qr + dt * vr + 0.5 * dt * dt * acc - q_ref[i, k + 1, r])
            c[i, k, 3 + r] = MM * (vr + dt * acc - v_ref[i, k + 1, r])
        for j in range(4):
            a_mat[i, k, 6 + j, 6 + j] = a
            b_mat[i, k, 6 + j, j] = 1.0 - a
            if k < h - 1:
                c[i, k, 6 + j] = t_ref[i, k, j] - t_ref[i, k + 1, j]
