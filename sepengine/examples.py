"""Built-in example cases.

``jeyakumar2006`` is the case of Jeyakumar & Nageswara Rao (2006), Tables 1-2 and Sec. 4: twelve
springs of 9360 N/m +- 3 % and 93.8 mm +- 3 %.  The paper does not give the spring radius, the
spring azimuths or the seat stations; the values chosen here are documented in the case's
``description`` and in docs/validation.md.  None of them changes the paper-model results except
through the CG offsets' moment arms, which do not depend on them (eq 15 with a force along k).
"""

from __future__ import annotations

from .case import SeparationCase

JEYAKUMAR2006_DESCRIPTION = (
    "Jeyakumar & Nageswara Rao (2006), 'Dynamics of satellite separation system', Tables 1-2. "
    "Not given by the paper, chosen here: spring radius 0.5 m (a 1 m interface ring); 12 springs "
    "evenly spaced from azimuth 0 deg; spring seats at station 7.0 m on the ongoing body and 7.1 m on "
    "the spent body (a separation plane 1.2 m aft of the satellite CG, 0.1 m compressed length); "
    "ECI velocity not given, so gravity is evaluated about the separation point. The 2 deg/s "
    "separation-system disturbance is a tolerance (0 +- 2 deg/s, 3 sigma) on the yaw rate of both "
    "bodies, the reading under which the paper's Table 4 spreads follow (docs/validation.md)."
)


def jeyakumar2006() -> SeparationCase:
    pct = "percent"
    return SeparationCase.model_validate({
        "name": "jeyakumar2006",
        "description": JEYAKUMAR2006_DESCRIPTION,
        "mission": {
            "time_since_launch_s": 1175.0,
            "altitude_m": 235000.0,
            "position_eci_m": [-5.04096e6, 4.2639e6, -3.63485e5],
            "r_deg_s": -0.0244915,
            "q_deg_s": 0.0863901,
            "p_deg_s": -0.00900853,
            "psi_deg": 1.06252,
            "theta_deg": 142.173,
            "phi_deg": -0.0716475,
            "disturbance_rate_deg_s": {"nominal": 0.0, "tolerance": 2.0},
            "disturbance_axis": [1.0, 0.0, 0.0],
        },
        "launch_site": {"longitude_deg": 80.23621, "geodetic_latitude_deg": 13.73204, "azimuth_deg": 102.0},
        "bodies": {
            "ongoing": {
                "mass_kg": {"nominal": 1582.6, "tolerance": 16.0},
                "cg_z_m": {"nominal": 5.8042, "tolerance": 0.005},
                "cg_y_m": {"nominal": 0.0182, "tolerance": 0.0025},
                "cg_x_m": {"nominal": 0.0010, "tolerance": 0.0025},
                "izz_kg_m2": {"nominal": 809.0, "tolerance": 5.0},
                "iyy_kg_m2": {"nominal": 769.0, "tolerance": 5.0},
                "ixx_kg_m2": {"nominal": 663.0, "tolerance": 5.0},
                "ixy_kg_m2": {"nominal": -24.0, "tolerance": 15.0},
                "ixz_kg_m2": {"nominal": -7.0, "tolerance": 15.0},
                "iyz_kg_m2": {"nominal": 11.0, "tolerance": 15.0},
            },
            "spent": {
                "mass_kg": {"nominal": 3200.0, "tolerance": 50.0},
                "cg_z_m": {"nominal": 12.258, "tolerance": 0.150},
                "cg_y_m": {"nominal": 0.0446, "tolerance": 0.040},
                "cg_x_m": {"nominal": -0.0727, "tolerance": 0.040},
                "izz_kg_m2": {"nominal": 3734.0, "tolerance": 10.0, "tolerance_kind": pct},
                "iyy_kg_m2": {"nominal": 32416.0, "tolerance": 10.0, "tolerance_kind": pct},
                "ixx_kg_m2": {"nominal": 32741.0, "tolerance": 10.0, "tolerance_kind": pct},
                "ixy_kg_m2": {"nominal": -17.0, "tolerance": 100.0, "tolerance_kind": pct},
                "ixz_kg_m2": {"nominal": 179.0, "tolerance": 100.0, "tolerance_kind": pct},
                "iyz_kg_m2": {"nominal": -414.0, "tolerance": 100.0, "tolerance_kind": pct},
            },
        },
        "springs": {
            "count": 12,
            "model": "paper",
            "stiffness_n_per_m": {"nominal": 9360.0, "tolerance": 3.0, "tolerance_kind": pct},
            "stroke_m": {"nominal": 0.0938, "tolerance": 3.0, "tolerance_kind": pct},
            "radius_m": 0.5,
            "first_azimuth_deg": 0.0,
            "station_ongoing_m": 7.0,
            "station_spent_m": 7.1,
        },
        "critical_pairs": [
            {"name": "interface_rim_0deg", "ongoing": {"x_m": 0.5, "y_m": 0.0, "z_m": 7.0},
             "spent": {"x_m": 0.5, "y_m": 0.0, "z_m": 7.1}},
            {"name": "interface_rim_90deg", "ongoing": {"x_m": 0.0, "y_m": -0.5, "z_m": 7.0},
             "spent": {"x_m": 0.0, "y_m": -0.5, "z_m": 7.1}},
        ],
    })


EXAMPLES = {"jeyakumar2006": jeyakumar2006}
