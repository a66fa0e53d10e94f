"""Array layout shared by the case packer, the kernel and the outputs.

A batch of cases is three float64 arrays with a leading batch axis:

* ``params``  (B, N_PARAMS): scalar physical parameters, SI units, angles in radians;
* ``springs`` (B, n_springs, N_SPRING + 5 k): one row per spring; a case with tabulated force
  curves carries k curve intervals per row after the N_SPRING fixed columns (``S_CURVE0``);
* ``points``  (B, n_pairs, 6): critical-point pairs (ongoing x, y, station; spent x, y, station).

The state of one case is 24 numbers, 12 per body (the paper's 12 dof, Sec. 2.1), ongoing body
first: body-axis velocity relative to the CBI frame (m/s), CBI position of the CG (m), body rates
r, q, p (rad/s), Euler angles psi, theta, phi w.r.t. the LPI frame (rad).
"""

from __future__ import annotations

# --- state, per body -----------------------------------------------------------------------
VX, VY, VZ, X, Y, Z, R, Q, P, PSI, THETA, PHI = range(12)
N_BODY_STATE = 12
N_STATE = 2 * N_BODY_STATE
ONGOING, SPENT = 0, 1
BODY_NAMES = ("ongoing", "spent")
DOF_NAMES = (
    "v_x_m_s", "v_y_m_s", "v_z_m_s", "x_m", "y_m", "z_m",
    "r_deg_s", "q_deg_s", "p_deg_s", "psi_deg", "theta_deg", "phi_deg",
)

# --- scalar parameters ----------------------------------------------------------------------
# per body b, offset BODY0 + b * N_BODY_PARAMS
B_MASS, B_CGX, B_CGY, B_CGZ, B_IXX, B_IYY, B_IZZ, B_IXY, B_IXZ, B_IYZ = range(10)
N_BODY_PARAMS = 10
BODY0 = 0
_m = BODY0 + 2 * N_BODY_PARAMS
(
    R0, Q0, P0,  # initial body rates, rad/s
    PSI0, THETA0, PHI0,  # initial attitude w.r.t. LPI, rad
    DIST_RATE,  # separation-system disturbance rate, rad/s
    DIST_AX, DIST_AY, DIST_AZ,  # unit body axis of the disturbance
    RX, RY, RZ,  # ECI position of the combined CG, m
    VX_ECI, VY_ECI, VZ_ECI,  # ECI velocity of the combined CG (0 = frozen), m/s
    LON, LAT_GD, AZ,  # launch site longitude, geodetic latitude, azimuth, rad
    MU, J2, J3, J4, RE, RP, OMEGA_E,  # Earth
    GRAVITY_ON, GRAVITY_MOMENT_ON, SPRING_MODEL, COAST_S,  # options
) = range(_m, _m + 30)
N_PARAMS = _m + 30

SPRING_MODEL_PAPER = 0.0
SPRING_MODEL_CONTACT = 1.0
SPRING_MODEL_PLUNGER = 2.0

# --- per spring -----------------------------------------------------------------------------
# S_K of a spring with a force curve is its secant stiffness F(xi)/xi at the initial compression
# (it sets only the quarter period t_q, the unit of the step); S_CURVE_N is its number of curve
# intervals (0: linear, kappa * compression), S_FSCALE the factor on the whole curve (nominal 1);
# S_HOUSING the body holding a plunger's housing (HOUSING_SPENT or HOUSING_ONGOING); S_FRICTION the
# Coulomb coefficient at a plunger's pad (0: none).  From S_CURVE_N on the row is the scalar
# kernel's per-spring curve record (scalar._curve_force_w).
(S_K, S_XI, S_RADIUS, S_AZ, S_STATION_M, S_STATION_S, S_ENABLED, S_CURVE_N, S_FSCALE, S_HOUSING,
 S_FRICTION) = range(11)
N_SPRING = 11
HOUSING_ONGOING, HOUSING_SPENT = 0.0, 1.0
#: Curve interval i of a spring: (compression at its start, m; the PCHIP cubic's coefficients c3,
#: c2, c1, c0 in powers of (compression - start), N/m^3, N/m^2, N/m, N) at S_CURVE0 + 5 i.
S_CURVE0 = N_SPRING
N_CURVE_COLS = 5

# --- kernel result codes ------------------------------------------------------------------------
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_GIMBAL = 2
STATUS_NO_RELEASE = 3
STATUS_EVENT = 4
STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NONFINITE: "the state became non-finite (the integration diverged)",
    STATUS_GIMBAL: "yaw attitude reached or crossed +-90 deg, the singularity of the Euler kinematics (eq 6)",
    STATUS_NO_RELEASE: "the springs did not release within 50 quarter periods",
    STATUS_EVENT: "a spring release could not be located within the step",
}
STATUS_NAMES = {
    STATUS_OK: "ok",
    STATUS_NONFINITE: "diverged",
    STATUS_GIMBAL: "gimbal_lock",
    STATUS_NO_RELEASE: "no_release",
    STATUS_EVENT: "event_failure",
}

# --- envelope clearance, per case (issue 15; kernel/scalar_run, results.py) -----------------------
# minimum signed distance between the two bodies' envelopes over the run (m), its time (s), the
# shapes that come closest (row index in each body's envelope), the witness points on the ongoing
# then the spent body (CBI, m), the distance at t = 0 (m), the distance evaluations made, then
# the 24 states at the minimum (for the spent-frame witnesses and the pictures).
C_MIN, C_TIME, C_SHAPE_ONGOING, C_SHAPE_SPENT = 0, 1, 2, 3
C_WITNESS_ONGOING, C_WITNESS_SPENT = 4, 7
C_INITIAL, C_EVALS = 10, 11
C_STATE = 12
N_CLEARANCE = C_STATE + N_STATE
