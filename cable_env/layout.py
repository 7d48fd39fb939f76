"""Column layout of the per-robot arrays the compiled kernels work on.

The simulation keeps every robot's data in a few 2-D float arrays (leading axis = robot),
so one compiled call advances a whole batch with a handful of arguments. Module-level
integers are compile-time constants for numba.
"""

# Plant row: the true (or nominal) plant of one robot. Filled by params.plant_row.
P_MASS = 0  # kg
P_GRAVITY = 1  # m/s²
P_DRAG = 2  # ½ ρ C_d A, kg/m
P_DAMPING = 3  # N·s/m
P_FEXT = 4  # 3 columns, N
P_TMIN = 7  # N
P_TMAX = 8  # N
P_LAG_HALF = 9  # exp(−h / (2 τ_a)); 0 when τ_a = 0
P_LAG_FULL = 10  # exp(−h / τ_a); 0 when τ_a = 0
P_PULLEYS = 11  # 12 columns: B_1..B_4, m
P_SIZE = 23

# Wind row: one robot's wind field (see cable_env.wind). Filled by WindSpec.encode.
W_BASE = 0  # V_b, m/s
W_HEADING = 1  # psi at t = 0, rad (direction the wind blows toward)
W_TURN = 2  # d psi / dt, rad/s
W_RAND_MAX = 3  # V_nmax, m/s
W_RAND_AMP = 4  # V_nmax · R, with R ~ U(−1, 1) drawn at reset
W_RAND_OMEGA = 5  # omega_n, rad/s
W_RAND_PHASE = 6  # phi_n, rad, drawn at reset
W_RAMP_START = 7  # t_r1, s
W_RAMP_PEAK = 8  # t_r2, s
W_RAMP_HOLD = 9  # t_r3, s
W_RAMP_AMP = 10  # V_rmax, m/s
W_EOG_START = 11  # s
W_EOG_PERIOD = 12  # T, s
W_EOG_AMP = 13  # V_gust, m/s
W_TURB_SIGMA = 14  # 3 columns (u, v, w), m/s
W_TURB_KIND = 17  # TURB_* below: how the turbulence nodes are produced
# Turbulence filter (TURB_FILTER): per axis (u, v, w) a two-state linear filter driven by
# white noise, discretised exactly over one control step (cable_env.wind):
#   x⁺ = Φ x + G n, n ~ N(0, I₂), G = chol(Q_d);  output C x⁺;  stationary start x = S n.
W_TURB_FILTER = 18  # 3 × TF_SIZE columns, axis-major
TF_PHI = 0  # Φ11, Φ12, Φ21, Φ22 (dimensionless)
TF_CHOL = 4  # G11, G21, G22 (lower Cholesky factor of Q_d; state units)
TF_OUT = 7  # C1, C2: m/s per state unit
TF_START = 9  # S11, S21, S22 (lower Cholesky factor of the stationary covariance)
TF_SIZE = 12
W_NGUST = W_TURB_FILTER + 3 * TF_SIZE  # number of gusts used
W_COS_HEADING = W_NGUST + 1  # cos psi_0
W_SIN_HEADING = W_NGUST + 2  # sin psi_0
W_RAND_DC = W_NGUST + 3  # cos(omega_n h / 2): one half-substep rotation of the random component
W_RAND_DS = W_NGUST + 4  # sin(omega_n h / 2)
W_GUST = W_NGUST + 5  # MAX_GUSTS × (start s, period s, amplitude m/s)
MAX_GUSTS = 8
W_SIZE = W_GUST + 3 * MAX_GUSTS

TURB_NONE = 0
TURB_FILTER = 1  # Dryden: the filter above, fed with the N_TURB standard normals
TURB_SERIES = 2  # Kaimal: the N_TURB columns hold the precomputed node values (u, v, w)

# Episode row: what else a robot's current scenario fixes.
E_STEPS = 0  # episode length in control steps (truncation)
E_POS_STD = 1  # m
E_VEL_STD = 2  # m/s
E_TEN_STD = 3  # N
E_TRAJ_KIND = 4  # trajectory code (cable_env.trajectories)
E_TRAJ = 5  # TRAJ_SIZE trajectory parameters
TRAJ_SIZE = 28
E_SIZE = E_TRAJ + TRAJ_SIZE

# State row: what the simulation integrates and remembers between steps.
S_Q = 0  # 3, m
S_QD = 3  # 3, m/s
S_T = 6  # 4, applied tensions, N
S_TURB = 10  # 3, turbulence (u, v, w) at the current control step, m/s
S_PREV_CMD = 13  # 4, tension command of the previous step, N
S_QMEAS = 17  # 3, last measured position (used by the wrench-mode allocator), m
S_TURB_X = 20  # 6, turbulence filter state (2 per axis) at the current control step
S_SIZE = 26

# Lane block: robots are integrated LANES at a time in structure-of-arrays form, so the
# compiler vectorises the RK4 across robots. Row r of a block holds one quantity for
# every lane: element r * LANES + lane of a flat scratch array.
LANES = 32
# State block (integrated; two of them alternate as RK4 input and output).
A_Q = 0  # 3 rows
A_QD = 3  # 3 rows
A_T = 6  # 4 rows: applied tension at the start of the RK4 substep
A_STATE = 10  # rows of a state block
# Input block (constant over the control step).
A_CMD = 0  # 4 rows: held tension command
A_PULLEYS = 4  # 12 rows
A_DRAG = 16
A_INV_MASS = 17
A_GRAVITY = 18
A_DAMPING = 19
A_FEXT = 20  # 3 rows
A_LAG_HALF = 23
A_LAG_FULL = 24
A_WIND = 25  # 3 (2 substeps + 1) rows: wind samples, sample-major


# Counters (columns of the R_COUNT segment).
I_STEP = 0  # control steps taken in this episode
I_ROW = 1  # next row of the noise buffer
I_ACTIVE = 2  # 0: skip this robot in the next step (it was just reset)
I_SIZE = 3

# Shared row: the task settings (K_*) followed by the nominal plant row (P_*).
K_DT = 0
K_SUBSTEPS = 1
K_MODE = 2  # 0 tension, 1 wrench
K_ERROR_SCALE = 3
K_TV_WEIGHT = 4
K_FAILURE_PENALTY = 5
K_MAX_ERROR = 6
K_WRENCH_SCALE = 7
K_SIZE = 8
SHARED_NOMINAL = K_SIZE
SHARED_SIZE = K_SIZE + P_SIZE

# A robot's float data is one row of the simulation's ``rows`` array: these segments.
R_STATE = 0
R_PLANT = R_STATE + S_SIZE
R_WIND = R_PLANT + P_SIZE
R_EPISODE = R_WIND + W_SIZE
R_WORK = R_EPISODE + E_SIZE  # scratch of the wrench allocator and the next turbulence node
ALLOC_WORK = 40  # scratch floats of one allocation (cable_env.allocation)
WORK_TURB = ALLOC_WORK  # 3 floats: turbulence at the next control step, m/s
WORK_TURB_X = ALLOC_WORK + 3  # 6 floats: turbulence filter state at the next control step
WORK_SIZE = ALLOC_WORK + 9
R_COUNT = R_WORK + WORK_SIZE  # I_SIZE counters (I_* below), stored as floats
R_SHARED = R_COUNT + 3  # the shared row (K_* then the nominal plant), the same for all robots
R_SIZE = R_SHARED + SHARED_SIZE

MODE_TENSION = 0
MODE_WRENCH = 1

# Noise buffer columns (standard normal draws). Each row belongs to one control-step node
# (row 0 of the block drawn at reset to node 0, the reset itself): TURB_FILTER reads
# N_TURB_SIZE standard normals there (at node 0 they draw the stationary start),
# TURB_SERIES reads the turbulence (u, v, w) at that node itself, m/s.
N_TURB = 0  # N_TURB_SIZE
N_TURB_SIZE = 6
N_POS = 6  # 3
N_VEL = 9  # 3
N_TEN = 12  # 4
N_SIZE = 16

# Output row of one step (info and reward), float64.
O_Q = 0
O_QD = 3
O_QREF = 6
O_QDREF = 9
O_T = 12
O_TCMD = 16
O_WINDV = 20
O_WINDF = 23
O_WINDSPEED = 26
O_FEASIBLE = 27  # 1: O_MARGIN ≥ 0 (physics only, no controller involved)
O_ERROR = 28
O_WRENCH_ERR = 29
O_TIME = 30
O_MARGIN = 31  # capacity margin of the force the reference needs in the true wind now, N
O_SATURATED = 32  # 1: the controller's request was clipped (action, or wrench allocation)
O_REWARD = 33
O_TERMINATED = 34
O_TRUNCATED = 35
O_FAILURE = 36  # FAIL_* code
O_SIZE = 37

FAIL_NONE = 0
FAIL_FRAME = 1  # left the frame (x, y outside the pulley rectangle, or z above the pulleys)
FAIL_GROUND = 2  # z <= 0
FAIL_ERROR = 3  # tracking error beyond TaskParams.max_error
FAIL_NONFINITE = 4  # NaN or inf in the state

# Observation (float32), see cable_env.observation for the documented table.
OBS_ERR = 0
OBS_ERR_RATE = 3
OBS_POS = 6
OBS_VEL = 9
OBS_REF_VEL = 12
OBS_REF_ACC = 15
OBS_TENSION = 18
OBS_SIZE = 22
POS_SCALE = 0.1  # 1/m: the observed position is q / 10 m
TENSION_SCALE = 0.01  # 1/N: the observed tensions are T / 100 N
# Observation bounds per group (after scaling); values are clipped into them.
OBS_LIM_ERR = 30.0  # m
OBS_LIM_RATE = 50.0  # m/s (error rate, velocity, reference velocity)
OBS_LIM_POS = 5.0  # ×10 m
OBS_LIM_ACC = 100.0  # m/s²
OBS_LIM_TENSION = 10.0  # ×100 N
