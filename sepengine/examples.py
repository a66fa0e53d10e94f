"""Built-in example cases (``sepengine example --list``).

``jeyakumar2006`` is the case of Jeyakumar & Nageswara Rao (2006), Tables 1-2 and Sec. 4: twelve
springs of 9360 N/m +- 3 % and 93.8 mm +- 3 %.  The paper does not give the spring radius, the
spring azimuths or the seat stations; the values chosen here are documented in the case's
``description`` and in docs/validation.md.  None of them changes the paper-model results except
through the CG offsets' moment arms, which do not depend on them (eq 15 with a force along k).

``smallsat_ring`` is illustrative, not a flight case: a small satellite pushed off an upper stage by
six guided plunger springs with a measured-style force-stroke curve (the plunger model), the kind of
case a ring-separation study disperses.

``jeyakumar2006_envelopes`` is illustrative too: the paper's case with envelopes (an adapter cone and
stage cylinder on the stage, a bus cylinder with an antenna box on the satellite) and a 10 mm
clearance margin, for the envelope clearance (docs/validation.md, clearance).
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
    """The paper's case: 12 paper-model springs between a 1583 kg satellite and a 3200 kg stage."""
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


SMALLSAT_RING_DESCRIPTION = (
    "Illustrative small-satellite ring separation (not a flight case; every number is made up to be "
    "plausible): a 120 kg satellite on a 15-inch-class ring (springs at radius 0.19 m) pushed off a "
    "900 kg upper stage by six guided plunger springs, housings in the stage, pads on the satellite's "
    "ring, each with a measured-style force-stroke curve (90 N preload rising to 300 N at 40 mm, "
    "38 mm initial compression), curve tolerance +-5 % and stroke +-3 % (3 sigma) on each spring "
    "independently. Satellite CG 5 mm off the axis (+-3 mm). Separation state: the orbit of the "
    "jeyakumar2006 example, small residual rates, a 0 +-0.3 deg/s separation-system disturbance."
)

#: Force (N) against compression (m) of one plunger spring, as a spring-test report would tabulate it.
SMALLSAT_RING_CURVE = [(0.0, 90.0), (0.01, 134.0), (0.02, 183.0), (0.03, 238.0), (0.04, 300.0)]


def smallsat_ring() -> SeparationCase:
    """Illustrative: 6 plunger springs with a force curve push a 120 kg satellite off a 900 kg stage."""
    pct = "percent"
    return SeparationCase.model_validate({
        "name": "smallsat_ring",
        "description": SMALLSAT_RING_DESCRIPTION,
        "mission": {
            "position_eci_m": [-5.04096e6, 4.2639e6, -3.63485e5],
            "r_deg_s": 0.02, "q_deg_s": -0.01, "p_deg_s": 0.05,
            "psi_deg": 1.0, "theta_deg": 142.0, "phi_deg": 0.0,
            "disturbance_rate_deg_s": {"nominal": 0.0, "tolerance": 0.3},
            "disturbance_axis": [1.0, 0.0, 0.0],
        },
        "launch_site": {"longitude_deg": 80.23621, "geodetic_latitude_deg": 13.73204, "azimuth_deg": 102.0},
        "bodies": {
            "ongoing": {
                "mass_kg": {"nominal": 120.0, "tolerance": 2.0},
                "cg_x_m": {"nominal": 0.003, "tolerance": 0.003},
                "cg_y_m": {"nominal": 0.004, "tolerance": 0.003},
                "cg_z_m": {"nominal": 0.55, "tolerance": 0.01},
                "ixx_kg_m2": {"nominal": 12.5, "tolerance": 5.0, "tolerance_kind": pct},
                "iyy_kg_m2": {"nominal": 13.2, "tolerance": 5.0, "tolerance_kind": pct},
                "izz_kg_m2": {"nominal": 9.1, "tolerance": 5.0, "tolerance_kind": pct},
                "ixy_kg_m2": {"nominal": 0.2, "tolerance": 0.2},
            },
            "spent": {
                "mass_kg": {"nominal": 900.0, "tolerance": 10.0},
                "cg_x_m": {"nominal": -0.01, "tolerance": 0.01},
                "cg_y_m": {"nominal": 0.008, "tolerance": 0.01},
                "cg_z_m": {"nominal": 2.2, "tolerance": 0.05},
                "ixx_kg_m2": {"nominal": 720.0, "tolerance": 10.0, "tolerance_kind": pct},
                "iyy_kg_m2": {"nominal": 705.0, "tolerance": 10.0, "tolerance_kind": pct},
                "izz_kg_m2": {"nominal": 310.0, "tolerance": 10.0, "tolerance_kind": pct},
            },
        },
        "springs": {
            "count": 6,
            "model": "plunger",
            "housing": "spent",
            "force_curve": SMALLSAT_RING_CURVE,
            "force_curve_scale": {"nominal": 1.0, "tolerance": 5.0, "tolerance_kind": pct},
            "stroke_m": {"nominal": 0.038, "tolerance": 3.0, "tolerance_kind": pct},
            "radius_m": 0.19,
            "first_azimuth_deg": 30.0,
            "station_ongoing_m": 1.0,
            "station_spent_m": 1.06,
        },
        "spring_tolerances": "independent",
        "critical_pairs": [
            {"name": "ring_rim_0deg", "ongoing": {"x_m": 0.2, "y_m": 0.0, "z_m": 1.0},
             "spent": {"x_m": 0.2, "y_m": 0.0, "z_m": 1.0}},
            {"name": "ring_rim_90deg", "ongoing": {"x_m": 0.0, "y_m": -0.2, "z_m": 1.0},
             "spent": {"x_m": 0.0, "y_m": -0.2, "z_m": 1.0}},
        ],
        "integration": {"coast_duration_s": 0.5},
    })


JEYAKUMAR2006_ENVELOPES_DESCRIPTION = (
    "Illustrative (not from the paper): the jeyakumar2006 case with geometric envelopes, for the clearance "
    "check of issue 15. Satellite (ongoing): a bus cylinder of radius 0.64 m from station 4.6 to 7.0 m and "
    "an antenna box (0.2 x 0.1 x 0.45 m) on a stand-off on the -Y side, its inner face 0.6395 m from the "
    "axis, hanging from station 6.8 to 7.25 m, past the separation plane into the adapter's bay. Stage "
    "(spent): an adapter cone frustum from radius 0.55 m at station 7.1 m to 1.0 m at 8.0 m and a stage "
    "cylinder of radius 1.0 m from 8.0 to 16.0 m. The antenna's lower inner edge starts 13 mm from the "
    "cone; the separation-system disturbance (0 +- 2 deg/s about the yaw axis) tips it toward the cone "
    "early in the stroke. Clearance margin 10 mm; coast 1 s."
)


def jeyakumar2006_envelopes() -> SeparationCase:
    """Illustrative: the paper's case with a cylinder-cone adapter envelope on the stage and a cylinder
    with a protruding antenna box on the satellite (issue 15's done-when case)."""
    d = jeyakumar2006().model_dump(mode="json")
    d["name"] = "jeyakumar2006_envelopes"
    d["description"] = JEYAKUMAR2006_ENVELOPES_DESCRIPTION
    d["bodies"]["ongoing"]["envelope"] = [
        {"kind": "cylinder", "name": "bus", "station_from_m": 4.6, "station_to_m": 7.0, "radius_m": 0.64},
        {"kind": "box", "name": "antenna", "x_m": 0.0, "y_m": -0.6895, "station_m": 7.025,
         "size_m": [0.2, 0.1, 0.45]},
    ]
    d["bodies"]["spent"]["envelope"] = [
        {"kind": "frustum", "name": "adapter_cone", "station_from_m": 7.1, "station_to_m": 8.0,
         "radius_from_m": 0.55, "radius_to_m": 1.0},
        {"kind": "cylinder", "name": "stage", "station_from_m": 8.0, "station_to_m": 16.0, "radius_m": 1.0},
    ]
    d["clearance_margin_m"] = 0.010
    d["integration"]["coast_duration_s"] = 1.0
    return SeparationCase.model_validate(d)


EXAMPLES = {"jeyakumar2006": jeyakumar2006, "smallsat_ring": smallsat_ring,
            "jeyakumar2006_envelopes": jeyakumar2006_envelopes}
