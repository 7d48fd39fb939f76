"""The compiled physics step and reset of a block of robots.

:func:`step_block` advances every active robot of one block by one control step: map the
action to a tension command (tension mode) or allocate a wrench (wrench mode), advance
the turbulence, fill the wind samples, integrate with RK4, evaluate the reference and the
capacity margin of the force it needs, measure the state with the scenario's sensor
noise, then write the output row (:data:`~cable_env.sim.layout.OUTPUT`) and the plant's
own failure code (frame, ground, non-finite state). The per-robot work is the
composition of the primitives in :mod:`dynamics`, :mod:`wind`, :mod:`trajectories`,
:mod:`allocation` and :mod:`capacity`; nothing here restates their formulas. What the
task makes of the output row (observation, reward, termination) is not physics and is
computed one layer up (:mod:`cable_env.task`), which composes these functions into
the env's compiled step.

Robots go through in blocks of ``layout.LANES``: a scalar pass prepares each robot's lane
(command, wind samples), the lane integrator advances the whole block, and a scalar pass
writes the outputs. Arguments (leading axis = robot; columns in :mod:`cable_env.sim.layout`):
``rows`` (N, R) floats (state, plant, wind, episode, scratch, counters and the shared
settings/nominal row), ``noise`` (N, chunk, 16), ``action`` (N, 3 or 4), ``out`` (N, O),
``blocks`` (number of blocks, lane block size) scratch.
"""

from __future__ import annotations

import math

from numba import njit

from cable_env.sim import layout as L
from cable_env.sim.allocation import allocate_one
from cable_env.sim.capacity import capacity_margin_one
from cable_env.sim.dynamics import (
    integrate_lanes,
    load_lane,
    split_block,
    store_lane,
    wind_force_one,
)
from cable_env.sim.trajectories import reference_one
from cable_env.sim.turbulence import turbulence_start_one, turbulence_step_one
from cable_env.sim.wind import fill_wind_samples, wind_velocity_one


@njit(cache=True, inline="always")
def measure_one(s, e, nz, ref, o, step):
    """The true and the measured state of row ``s``, and the reference ``ref``, into ``o``.

    The sensors add the episode's white noise (standard normals ``nz`` scaled by the
    episode row's standard deviations). The measurement of control step ``step``, with
    the reference of that step, goes into the state's ring of past observations, and
    the one of step ``step − k`` comes out (the episode's sensor delay k; before step k,
    the first of the episode): the whole observation arrives k steps late. That is what
    the output reports as measured (and the reference beside it) and what the
    wrench-mode allocator keeps; the true state and reference stay current.
    """
    size = L.MAX_DELAY_STEPS + 1
    k = int(step)
    put = L.S_MEAS_HIST + (k % size) * L.MEAS_SIZE
    for j in range(3):
        s[put + j] = s[L.S_Q + j] + e[L.E_POS_STD] * nz[L.N_POS + j]
        s[put + 3 + j] = s[L.S_QD + j] + e[L.E_VEL_STD] * nz[L.N_VEL + j]
    for c in range(4):
        s[put + 6 + c] = s[L.S_T + c] + e[L.E_TEN_STD] * nz[L.N_TEN + c]
    for j in range(9):
        s[put + 10 + j] = ref[j]
    get = L.S_MEAS_HIST + (max(k - int(e[L.E_DELAY]), 0) % size) * L.MEAS_SIZE
    for j in range(3):
        qm = s[get + j]
        s[L.S_QMEAS + j] = qm
        o[L.O_QMEAS + j] = qm
        o[L.O_QDMEAS + j] = s[get + 3 + j]
        o[L.O_Q + j] = s[L.S_Q + j]
        o[L.O_QD + j] = s[L.S_QD + j]
        o[L.O_QREF + j] = ref[j]
        o[L.O_QDREF + j] = ref[3 + j]
        o[L.O_QDDREF + j] = ref[6 + j]
    for j in range(9):
        o[L.O_REFMEAS + j] = s[get + 10 + j]
    for c in range(4):
        o[L.O_TMEAS + c] = s[get + 6 + c]
        o[L.O_T + c] = s[L.S_T + c]


@njit(cache=True, inline="always")
def _wind_force_output(s, p, o):
    """Wind force on the payload from the wind velocity already in ``o``."""
    fx, fy, fz = wind_force_one(
        s[L.S_QD],
        s[L.S_QD + 1],
        s[L.S_QD + 2],
        o[L.O_WINDV],
        o[L.O_WINDV + 1],
        o[L.O_WINDV + 2],
        p[L.P_DRAG],
    )
    o[L.O_WINDF], o[L.O_WINDF + 1], o[L.O_WINDF + 2] = fx, fy, fz
    return fx, fy, fz


@njit(cache=True, inline="always")
def _reference_margin_output(p, ref, o):
    """Capacity margin of the force the reference ``ref`` needs in the wind in ``o``.

    A payload on the reference needs W T = m q̈_d + m g e_z − F_w(V_w, q̇_d) + c q̇_d − F_ext
    (true plant): ``feasible`` says whether bounded tensions can give it, whatever the
    controller does.
    """
    wx, wy, wz = wind_force_one(
        ref[3], ref[4], ref[5], o[L.O_WINDV], o[L.O_WINDV + 1], o[L.O_WINDV + 2], p[L.P_DRAG]
    )
    m, c = p[L.P_MASS], p[L.P_DAMPING]
    margin = capacity_margin_one(
        p,
        ref[0],
        ref[1],
        ref[2],
        m * ref[6] - wx + c * ref[3] - p[L.P_FEXT],
        m * ref[7] - wy + c * ref[4] - p[L.P_FEXT + 1],
        m * (ref[8] + p[L.P_GRAVITY]) - wz + c * ref[5] - p[L.P_FEXT + 2],
    )
    o[L.O_MARGIN] = margin
    o[L.O_FEASIBLE] = 1.0 if margin >= 0.0 else 0.0


@njit(cache=True, inline="always")
def plant_failure(s, p):
    """The plant's own FAIL_* code of state row ``s`` (the tracking bound is the task's)."""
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
    return L.FAIL_NONE


@njit(cache=True, inline="always")
def _segments(r):
    """(state, plant, wind, episode, work, counters, shared) views of robot row ``r``."""
    return (
        r[L.R_STATE : L.R_PLANT],
        r[L.R_PLANT : L.R_WIND],
        r[L.R_WIND : L.R_EPISODE],
        r[L.R_EPISODE : L.R_WORK],
        r[L.R_WORK : L.R_COUNT],
        r[L.R_COUNT : L.R_SHARED],
        r[L.R_SHARED :],
    )


@njit(cache=True, inline="always")
def _prepare(i, lane, rows, noise, action, out, a, x0):
    """Command, turbulence and wind samples of robot ``i``, loaded into ``lane`` of ``a``."""
    s, p, w, _, work, count, shared = _segments(rows[i])
    o = out[i]
    dt = shared[L.K_DT]
    nsub = int(shared[L.K_SUBSTEPS])
    row = int(count[L.I_ROW])
    if row >= noise.shape[1]:
        row = 0  # never reached when Simulation refills; keeps memory access in bounds
    nz = noise[i, row]
    tmin, tmax = p[L.P_TMIN], p[L.P_TMAX]
    cmd = o[L.O_TCMD : L.O_TCMD + 4]
    # Saturated: the controller asked for more than it gets (a clipped action component,
    # or in wrench mode a force the allocator cannot meet within the bounds).
    clipped = False
    if int(shared[L.K_MODE]) == L.MODE_TENSION:
        for c in range(4):
            act = min(max(action[i, c], -1.0), 1.0)
            clipped = clipped or act != action[i, c]
            cmd[c] = tmin + 0.5 * (act + 1.0) * (tmax - tmin)
        o[L.O_WRENCH_ERR] = 0.0
    else:
        nominal = shared[L.SHARED_NOMINAL :]
        scale = shared[L.K_WRENCH_SCALE]
        for c in range(3):
            clipped = clipped or abs(action[i, c]) > 1.0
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
            work,
        )
        for c in range(4):
            cmd[c] = min(max(cmd[c], tmin), tmax)  # the winches' own limits
        clipped = clipped or not feasible
        o[L.O_WRENCH_ERR] = wrench_err
    o[L.O_SATURATED] = 1.0 if clipped else 0.0
    turb0 = s[L.S_TURB : L.S_TURB + 3]
    turb1 = work[L.WORK_TURB : L.WORK_TURB + 3]
    turbulence_step_one(
        w,
        s[L.S_TURB_X : L.S_TURB_X + 6],
        nz[L.N_TURB : L.N_TURB + L.N_TURB_SIZE],
        work[L.WORK_TURB_X : L.WORK_TURB_X + 6],
        turb1,
    )
    t0 = count[L.I_STEP] * dt
    nw = 3 * (2 * nsub + 1)
    lanes = L.LANES
    start = L.A_WIND * lanes + lane
    samples = a[start : start + nw * lanes : lanes]
    o[L.O_WINDSPEED] = fill_wind_samples(w, t0, dt / nsub, nsub, dt, turb0, turb1, samples)
    for j in range(3):  # the wind at the end of the step, reported in info
        o[L.O_WINDV + j] = samples[nw - 3 + j]
    load_lane(a, x0, lane, s, cmd, p)
    return row


@njit(cache=True, inline="always")
def _finish(i, row, rows, noise, out):
    """Everything after the integration: the output row of robot ``i``."""
    s, p, _, e, work, count, shared = _segments(rows[i])
    turb1 = work[L.WORK_TURB : L.WORK_TURB + 3]
    o = out[i]
    for j in range(3):
        s[L.S_TURB + j] = turb1[j]
    for j in range(6):
        s[L.S_TURB_X + j] = work[L.WORK_TURB_X + j]
    k = count[L.I_STEP] + 1.0
    count[L.I_STEP] = k
    t1 = k * shared[L.K_DT]
    _wind_force_output(s, p, o)
    ref = reference_one(int(e[L.E_TRAJ_KIND]), e[L.E_TRAJ :], t1)
    _reference_margin_output(p, ref, o)
    ex = ref[0] - s[L.S_Q]
    ey = ref[1] - s[L.S_Q + 1]
    ez = ref[2] - s[L.S_Q + 2]
    err = math.sqrt(ex * ex + ey * ey + ez * ez)
    measure_one(s, e, noise[i, row], ref, o, k)
    count[L.I_ROW] = row + 1
    change = 0.0
    for c in range(4):
        change += abs(o[L.O_TCMD + c] - s[L.S_PREV_CMD + c])
        s[L.S_PREV_CMD + c] = o[L.O_TCMD + c]
    o[L.O_CMD_CHANGE] = change
    o[L.O_ERROR] = err
    o[L.O_TIME] = t1
    o[L.O_FAILURE] = plant_failure(s, p)
    return 1 if row + 1 >= noise.shape[1] else 0


@njit(cache=True)
def step_block(block, rows, noise, action, out, blocks):
    """Advance robots ``block * LANES`` … of the batch; returns how many need new noise."""
    n = rows.shape[0]
    first = block * L.LANES
    lanes = min(L.LANES, n - first)
    nsub = int(rows[first, L.R_SHARED + L.K_SUBSTEPS])
    h = rows[first, L.R_SHARED + L.K_DT] / nsub
    a, x0, x1 = split_block(blocks[block], nsub)
    active = L.R_COUNT + L.I_ACTIVE
    for lane in range(lanes):
        i = first + lane
        if rows[i, active] == 0.0:  # just reset: integrate a harmless copy, keep nothing
            st = rows[i, L.R_STATE : L.R_PLANT]
            load_lane(a, x0, lane, st, st[L.S_T : L.S_T + 4], rows[i, L.R_PLANT : L.R_WIND])
        else:
            rows[i, L.R_COUNT + L.I_ROW] = _prepare(i, lane, rows, noise, action, out, a, x0)
    integrate_lanes(a, x0, x1, h, nsub, lanes)
    need = 0
    for lane in range(lanes):
        i = first + lane
        if rows[i, active] == 0.0:
            continue
        store_lane(x0, lane, rows[i, L.R_STATE : L.R_PLANT])
        need += _finish(i, int(rows[i, L.R_COUNT + L.I_ROW]), rows, noise, out)
    return need


@njit(cache=True)
def all_finite(action):
    """Whether every entry of ``action`` is finite."""
    for i in range(action.shape[0]):
        for c in range(action.shape[1]):
            if not math.isfinite(action[i, c]):
                return False
    return True


@njit(cache=True)
def reset_one(i, rows, noise, out):
    """Finish resetting robot ``i`` whose rows, q0, q̇0 and noise block are already set.

    The winches start at the tensions that give the true plant the reference acceleration
    at t = 0, W T₀ = m q̈_d + m g e_z − F_w(V_w, q̇₀) + c q̇₀ − F_ext (the same force as the
    reference margin), so the episode starts without a tension jump and q̈(0) = q̈_d(0).
    """
    s, p, w, e, work, count, _ = _segments(rows[i])
    o = out[i]
    ref = reference_one(int(e[L.E_TRAJ_KIND]), e[L.E_TRAJ :], 0.0)
    turb = s[L.S_TURB : L.S_TURB + 3]
    turbulence_start_one(  # node 0 of the turbulence, from the noise row of the reset
        w, noise[i, 0, L.N_TURB : L.N_TURB + L.N_TURB_SIZE], s[L.S_TURB_X : L.S_TURB_X + 6], turb
    )
    o[L.O_WINDV], o[L.O_WINDV + 1], o[L.O_WINDV + 2], o[L.O_WINDSPEED] = wind_velocity_one(
        w, 0.0, turb[0], turb[1], turb[2]
    )
    fx, fy, fz = _wind_force_output(s, p, o)
    _reference_margin_output(p, ref, o)
    m, c = p[L.P_MASS], p[L.P_DAMPING]
    tension = s[L.S_T : L.S_T + 4]
    _, werr = allocate_one(
        p,
        s[L.S_Q],
        s[L.S_Q + 1],
        s[L.S_Q + 2],
        m * ref[6] - fx + c * s[L.S_QD] - p[L.P_FEXT],
        m * ref[7] - fy + c * s[L.S_QD + 1] - p[L.P_FEXT + 1],
        m * (ref[8] + p[L.P_GRAVITY]) - fz + c * s[L.S_QD + 2] - p[L.P_FEXT + 2],
        p[L.P_TMIN],
        p[L.P_TMAX],
        tension,
        work,
    )
    for c in range(4):
        s[L.S_PREV_CMD + c] = tension[c]
        o[L.O_TCMD + c] = tension[c]
    count[L.I_STEP] = 0.0
    count[L.I_ROW] = 1.0  # row 0 is this observation's noise; steps use rows 1, 2, …
    measure_one(s, e, noise[i, 0], ref, o, 0)
    ex = ref[0] - s[L.S_Q]
    ey = ref[1] - s[L.S_Q + 1]
    ez = ref[2] - s[L.S_Q + 2]
    o[L.O_SATURATED] = 0.0  # no controller has acted yet
    o[L.O_ERROR] = math.sqrt(ex * ex + ey * ey + ez * ez)
    o[L.O_WRENCH_ERR] = werr
    o[L.O_TIME] = 0.0
    o[L.O_CMD_CHANGE] = 0.0
    o[L.O_FAILURE] = L.FAIL_NONE


@njit(cache=True)
def reset_robots(idx, rows, noise, out):
    """:func:`reset_one` for every robot index in ``idx``."""
    for j in range(idx.shape[0]):
        reset_one(idx[j], rows, noise, out)
