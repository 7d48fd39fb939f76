"""The compiled control step and reset of a batch of robots.

One call advances every active robot by one control step: map the action to a tension
command (tension mode) or allocate a wrench (wrench mode), advance the turbulence, fill
the wind samples, integrate with RK4, evaluate the reference, then write the observation,
the info row, the reward and the termination flags. The per-robot work is the composition
of the primitives in :mod:`dynamics`, :mod:`wind`, :mod:`trajectories` and
:mod:`allocation`; nothing here restates their formulas.

Array arguments (leading axis = robot; columns in :mod:`cable_env.layout`):
``state`` (N, S), ``ints`` (N, I), ``plant`` (N, P), ``nominal`` (P,), ``wind`` (N, W),
``episode`` (N, E), ``noise`` (N, chunk, 13), ``action`` (N, 3 or 4), ``task`` (K,),
``obs`` (N, 22) float32, ``out`` (N, O), ``work`` (N, WORK_SIZE + 3),
``wind_buf`` (N, 2 substeps + 1, 3).
"""

from __future__ import annotations

import math

from numba import njit, prange

from cable_env import layout as L
from cable_env.allocation import WORK_SIZE, allocate_one
from cable_env.dynamics import rk4_one, wind_force_one
from cable_env.trajectories import reference_one
from cable_env.wind import fill_wind_samples, turbulence_step_one, wind_velocity_one

KERNEL_WORK = WORK_SIZE + 3  # allocator scratch + the next turbulence node


@njit(cache=True, inline="always")
def _bounded(x, lim):
    """x clipped into [−lim, lim]; non-finite values (after a blow-up) read 0."""
    if not math.isfinite(x):
        return 0.0
    return min(max(x, -lim), lim)


@njit(cache=True)
def observe_one(s, e, nz, ref, ob, o):
    """Write the measured observation of state row ``s`` and the reference ``ref``."""
    for j in range(3):
        qm = s[L.S_Q + j] + e[L.E_POS_STD] * nz[L.N_POS + j]
        vm = s[L.S_QD + j] + e[L.E_VEL_STD] * nz[L.N_VEL + j]
        s[L.S_QMEAS + j] = qm
        ob[L.OBS_ERR + j] = _bounded(ref[j] - qm, L.OBS_LIM_ERR)
        ob[L.OBS_ERR_RATE + j] = _bounded(ref[3 + j] - vm, L.OBS_LIM_RATE)
        ob[L.OBS_POS + j] = _bounded(qm * L.POS_SCALE, L.OBS_LIM_POS)
        ob[L.OBS_VEL + j] = _bounded(vm, L.OBS_LIM_RATE)
        ob[L.OBS_REF_VEL + j] = _bounded(ref[3 + j], L.OBS_LIM_RATE)
        ob[L.OBS_REF_ACC + j] = _bounded(ref[6 + j], L.OBS_LIM_ACC)
        o[L.O_Q + j] = s[L.S_Q + j]
        o[L.O_QD + j] = s[L.S_QD + j]
        o[L.O_QREF + j] = ref[j]
        o[L.O_QDREF + j] = ref[3 + j]
        o[L.O_QDDREF + j] = ref[6 + j]
    for k in range(4):
        tm = s[L.S_T + k] + e[L.E_TEN_STD] * nz[L.N_TEN + k]
        ob[L.OBS_TENSION + k] = _bounded(tm * L.TENSION_SCALE, L.OBS_LIM_TENSION)
        o[L.O_T + k] = s[L.S_T + k]


@njit(cache=True)
def _wind_outputs(s, p, w, t, turb, o):
    wx, wy, wz, v = wind_velocity_one(w, t, turb[0], turb[1], turb[2])
    fx, fy, fz = wind_force_one(s[L.S_QD], s[L.S_QD + 1], s[L.S_QD + 2], wx, wy, wz, p[L.P_DRAG])
    o[L.O_WINDV], o[L.O_WINDV + 1], o[L.O_WINDV + 2] = wx, wy, wz
    o[L.O_WINDF], o[L.O_WINDF + 1], o[L.O_WINDF + 2] = fx, fy, fz
    o[L.O_WINDSPEED] = v
    return fx, fy, fz


@njit(cache=True)
def _failure(s, p, err, max_error):
    """FAIL_* code of state row ``s``."""
    for j in range(6):
        if not math.isfinite(s[j]):
            return L.FAIL_NONFINITE
    x, y, z = s[L.S_Q], s[L.S_Q + 1], s[L.S_Q + 2]
    if z <= 0.0:
        return L.FAIL_GROUND
    xmin = ymin = zmax = math.inf
    xmax = ymax = -math.inf
    for k in range(4):
        bx, by, bz = p[L.P_PULLEYS + 3 * k], p[L.P_PULLEYS + 3 * k + 1], p[L.P_PULLEYS + 3 * k + 2]
        xmin, xmax = min(xmin, bx), max(xmax, bx)
        ymin, ymax = min(ymin, by), max(ymax, by)
        zmax = min(zmax, bz)
    if x < xmin or x > xmax or y < ymin or y > ymax or z >= zmax:
        return L.FAIL_FRAME
    if err > max_error:
        return L.FAIL_ERROR
    return L.FAIL_NONE


@njit(cache=True)
def step_one(
    i, state, ints, plant, nominal, wind, episode, noise, action, task, obs, out, work, wind_buf
):
    """Advance robot ``i``; returns 1 if its noise buffer must be refilled, else 0."""
    if ints[i, L.I_ACTIVE] == 0:
        return 0
    s, p, w, e = state[i], plant[i], wind[i], episode[i]
    o, ob = out[i], obs[i]
    dt = task[L.K_DT]
    nsub = int(task[L.K_SUBSTEPS])
    h = dt / nsub
    k = ints[i, L.I_STEP]
    t0 = k * dt
    row = ints[i, L.I_ROW]
    if row >= noise.shape[1]:
        row = 0  # never reached when Simulation refills; keeps memory access in bounds
    nz = noise[i, row]
    tmin, tmax = p[L.P_TMIN], p[L.P_TMAX]
    cmd = o[L.O_TCMD : L.O_TCMD + 4]

    # 1. Tension command: clipped action mapped onto the winch range, or an allocated wrench.
    feasible = True
    wrench_err = 0.0
    if int(task[L.K_MODE]) == L.MODE_TENSION:
        for c in range(4):
            a = min(max(action[i, c], -1.0), 1.0)
            cmd[c] = tmin + 0.5 * (a + 1.0) * (tmax - tmin)
    else:
        scale = task[L.K_WRENCH_SCALE]
        fx = scale * min(max(action[i, 0], -1.0), 1.0)
        fy = scale * min(max(action[i, 1], -1.0), 1.0)
        fz = nominal[L.P_MASS] * nominal[L.P_GRAVITY] + scale * min(max(action[i, 2], -1.0), 1.0)
        feasible, wrench_err = allocate_one(
            nominal,
            s[L.S_QMEAS],
            s[L.S_QMEAS + 1],
            s[L.S_QMEAS + 2],
            fx,
            fy,
            fz,
            nominal[L.P_TMIN],
            nominal[L.P_TMAX],
            cmd,
            work[i],
        )
        for c in range(4):
            cmd[c] = min(max(cmd[c], tmin), tmax)

    # 2. Turbulence at the next control step, then the wind over this one.
    turb0 = s[L.S_TURB : L.S_TURB + 3]
    turb1 = work[i, WORK_SIZE : WORK_SIZE + 3]
    turbulence_step_one(w, turb0, nz[L.N_TURB : L.N_TURB + 3], turb1)
    wb = wind_buf[i]
    fill_wind_samples(w, t0, h, nsub, dt, turb0, turb1, wb)

    # 3. Mechanics.
    rk4_one(s, cmd, p, wb, h, nsub)
    for j in range(3):
        s[L.S_TURB + j] = turb1[j]
    k += 1
    t1 = k * dt
    ints[i, L.I_STEP] = k

    # 4. Outputs at the end of the step.
    _wind_outputs(s, p, w, t1, turb1, o)
    ref = reference_one(int(e[L.E_TRAJ_KIND]), e[L.E_TRAJ :], t1)
    ex = ref[0] - s[L.S_Q]
    ey = ref[1] - s[L.S_Q + 1]
    ez = ref[2] - s[L.S_Q + 2]
    err = math.sqrt(ex * ex + ey * ey + ez * ez)
    observe_one(s, e, nz, ref, ob, o)
    ints[i, L.I_ROW] = row + 1
    failure = _failure(s, p, err, task[L.K_MAX_ERROR])
    tv = 0.0
    for c in range(4):
        tv += abs(cmd[c] - s[L.S_PREV_CMD + c])
        s[L.S_PREV_CMD + c] = cmd[c]
    terminated = failure != L.FAIL_NONE
    if failure == L.FAIL_NONFINITE:
        err = task[L.K_MAX_ERROR]
    reward = -err / task[L.K_ERROR_SCALE] - task[L.K_TV_WEIGHT] * tv / (tmax - tmin)
    if terminated:
        reward -= task[L.K_FAILURE_PENALTY]
    o[L.O_FEASIBLE] = 1.0 if feasible else 0.0
    o[L.O_ERROR] = err
    o[L.O_WRENCH_ERR] = wrench_err
    o[L.O_TIME] = t1
    o[L.O_REWARD] = reward
    o[L.O_TERMINATED] = 1.0 if terminated else 0.0
    o[L.O_TRUNCATED] = 1.0 if (not terminated and k >= e[L.E_STEPS]) else 0.0
    o[L.O_FAILURE] = failure
    return 1 if row + 1 >= noise.shape[1] else 0


@njit(cache=True)
def _all_finite(action):
    for i in range(action.shape[0]):
        for c in range(action.shape[1]):
            if not math.isfinite(action[i, c]):
                return False
    return True


@njit(cache=True)
def step_serial(
    state, ints, plant, nominal, wind, episode, noise, action, task, obs, out, work, wind_buf
):
    """Step all robots in one thread; returns −1 on a non-finite action (nothing changed),
    else the number of robots whose noise buffer needs a refill."""
    if not _all_finite(action):
        return -1
    need = 0
    for i in range(state.shape[0]):
        need += step_one(
            i,
            state,
            ints,
            plant,
            nominal,
            wind,
            episode,
            noise,
            action,
            task,
            obs,
            out,
            work,
            wind_buf,
        )
    return need


@njit(cache=True, parallel=True)
def step_parallel(
    state, ints, plant, nominal, wind, episode, noise, action, task, obs, out, work, wind_buf
):
    """:func:`step_serial` over all cores; identical results robot by robot."""
    if not _all_finite(action):
        return -1
    need = 0
    for i in prange(state.shape[0]):
        need += step_one(
            i,
            state,
            ints,
            plant,
            nominal,
            wind,
            episode,
            noise,
            action,
            task,
            obs,
            out,
            work,
            wind_buf,
        )
    return need


@njit(cache=True)
def reset_one(i, state, ints, plant, wind, episode, noise, obs, out, work):
    """Finish resetting robot ``i`` whose rows, q0, q̇0 and turbulence are already set.

    The winches start at the tensions that balance gravity, the reference acceleration and
    the wind at t = 0 for the true plant, so the episode starts without a tension jump.
    """
    s, p, w, e = state[i], plant[i], wind[i], episode[i]
    o, ob = out[i], obs[i]
    ref = reference_one(int(e[L.E_TRAJ_KIND]), e[L.E_TRAJ :], 0.0)
    turb = s[L.S_TURB : L.S_TURB + 3]
    fx, fy, fz = _wind_outputs(s, p, w, 0.0, turb, o)
    m = p[L.P_MASS]
    tension = s[L.S_T : L.S_T + 4]
    feasible, werr = allocate_one(
        p,
        s[L.S_Q],
        s[L.S_Q + 1],
        s[L.S_Q + 2],
        m * ref[6] - fx,
        m * ref[7] - fy,
        m * (ref[8] + p[L.P_GRAVITY]) - fz,
        p[L.P_TMIN],
        p[L.P_TMAX],
        tension,
        work[i],
    )
    for c in range(4):
        s[L.S_PREV_CMD + c] = tension[c]
        o[L.O_TCMD + c] = tension[c]
    ints[i, L.I_STEP] = 0
    ints[i, L.I_ROW] = 1  # row 0 is this observation's noise; steps use rows 1, 2, …
    observe_one(s, e, noise[i, 0], ref, ob, o)
    ex = ref[0] - s[L.S_Q]
    ey = ref[1] - s[L.S_Q + 1]
    ez = ref[2] - s[L.S_Q + 2]
    o[L.O_FEASIBLE] = 1.0 if feasible else 0.0
    o[L.O_ERROR] = math.sqrt(ex * ex + ey * ey + ez * ez)
    o[L.O_WRENCH_ERR] = werr
    o[L.O_TIME] = 0.0
    o[L.O_REWARD] = 0.0
    o[L.O_TERMINATED] = 0.0
    o[L.O_TRUNCATED] = 0.0
    o[L.O_FAILURE] = L.FAIL_NONE


@njit(cache=True)
def reset_robots(idx, state, ints, plant, wind, episode, noise, obs, out, work):
    for j in range(idx.shape[0]):
        reset_one(idx[j], state, ints, plant, wind, episode, noise, obs, out, work)
