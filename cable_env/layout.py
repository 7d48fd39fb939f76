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
W_TURB_DECAY = 17  # 3 columns, a = exp(−dt / T)
W_TURB_GAIN = 20  # 3 columns, sigma · sqrt(1 − a²)
W_NGUST = 23  # number of gusts used
W_GUST = 24  # MAX_GUSTS × (start s, period s, amplitude m/s)
MAX_GUSTS = 8
W_SIZE = W_GUST + 3 * MAX_GUSTS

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
S_SIZE = 20

# Integer row.
I_STEP = 0  # control steps taken in this episode
I_ROW = 1  # next row of the noise buffer
I_ACTIVE = 2  # 0: skip this robot in the next step (it was just reset)
I_SIZE = 3

# Task row: settings shared by the batch.
K_DT = 0
K_SUBSTEPS = 1
K_MODE = 2  # 0 tension, 1 wrench
K_ERROR_SCALE = 3
K_TV_WEIGHT = 4
K_FAILURE_PENALTY = 5
K_MAX_ERROR = 6
K_WRENCH_SCALE = 7
K_SIZE = 8

MODE_TENSION = 0
MODE_WRENCH = 1

# Noise buffer columns (standard normal draws).
N_TURB = 0  # 3
N_POS = 3  # 3
N_VEL = 6  # 3
N_TEN = 9  # 4
N_SIZE = 13

# Output row of one step (info and reward), float64.
O_Q = 0
O_QD = 3
O_QREF = 6
O_QDREF = 9
O_QDDREF = 12
O_T = 15
O_TCMD = 19
O_WINDV = 23
O_WINDF = 26
O_WINDSPEED = 29
O_FEASIBLE = 30
O_ERROR = 31
O_WRENCH_ERR = 32
O_TIME = 33
O_REWARD = 34
O_TERMINATED = 35
O_TRUNCATED = 36
O_FAILURE = 37  # FAIL_* code
O_SIZE = 38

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
