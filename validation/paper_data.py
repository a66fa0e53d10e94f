"""The published numbers of Jeyakumar & Nageswara Rao (2006), "Dynamics of satellite separation
system", Acta Astronautica 59 (2006) (Tables 3 and 4, Sec. 4 text), transcribed once here.

Units as printed: m/s, m, deg/s, deg.  Table 3's two angle columns are printed as "theta" and
"psi" but hold ~1.5 deg and ~142.18 deg, i.e. yaw psi and pitch theta of Tables 1 and 4: they are
stored here under the names of the quantities they hold (psi_deg ~1.5, theta_deg ~142.18); see
docs/validation.md for the evidence.
"""

from __future__ import annotations

DOF = ("v_x_m_s", "v_y_m_s", "v_z_m_s", "x_m", "y_m", "z_m",
       "r_deg_s", "q_deg_s", "p_deg_s", "psi_deg", "theta_deg", "phi_deg")

#: Table 3, ongoing body, nominal parameters, per integration step (normalised by t_q).
#: Printed column order: v_x v_y v_z x y z r q p "theta" "psi" phi.
TABLE3 = {
    0.1: dict(zip(DOF, (1.3539, -0.4333, 0.4792, 0.0945, -0.0110, 4.3590, 3.6326, 0.0600, 0.0239,
                        1.5102, 142.1836, -0.0690))),
    0.01: dict(zip(DOF, (1.3719, -0.4355, 0.4773, 0.1032, -0.0120, 4.3621, 3.6331, 0.0600, 0.0239,
                         1.5248, 142.1836, -0.0689))),
    0.001: dict(zip(DOF, (1.3764, -0.4360, 0.4768, 0.1045, -0.0122, 4.3626, 3.6331, 0.0600, 0.0240,
                          1.5274, 142.1836, -0.0688))),
}

#: Table 4: expected value and standard deviation of the 12 dof, both bodies (FOSM, eqs 21-22).
TABLE4_MEAN = {
    "ongoing": dict(zip(DOF, (1.37196, -0.28197, 0.4754, 0.10321, -0.01211, 4.36191, 1.49115, 0.06009, 0.02311,
                              1.21645, 142.18363, -0.06893))),
    "spent": dict(zip(DOF, (1.36914, -0.16397, -0.49118, 0.10321, -0.01219, -2.18456, 0.06419, -0.04549, -0.00173,
                            1.05495, 142.17345, -0.07131))),
}
TABLE4_STD = {
    "ongoing": dict(zip(DOF, (0.01089, 0.05270, 0.00373, 0.00102, 0.00012, 0.00173, 1.0214, 0.11469, 0.01022,
                              0.10326, 0.011, 0.00099))),
    "spent": dict(zip(DOF, (0.00609, 0.02479, 0.00282, 0.00092, 0.00012, 0.05, 0.66693, 0.02467, 0.00587,
                            0.10136, 0.00236, 0.00057))),
}

#: Sec. 4 text.
TEXT = {
    "expected_body_rate_ongoing_deg_s": 1.49762,
    "expected_body_rate_spent_deg_s": 1.02737,
    "max_body_rate_ongoing_deg_s": 4.55899,
    "max_body_rate_spent_deg_s": 2.65991,
    "expected_relative_velocity_m_s": 0.97488,
    "relative_velocity_range_m_s": (0.94954, 1.00023),
    "expected_relative_distance_m": 6.54609,
    "relative_distance_range_m": (6.39599, 6.69618),
    "initial_cg_distance_m": 6.4538,
    "gap_m": 0.092,
}
