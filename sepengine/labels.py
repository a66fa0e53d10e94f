"""The one table of output names: every key the engine emits -> a name for people, a unit and a group.

Keys are the engine's vocabulary (``sepengine.results``: the outputs of a batch, the nominal
report's ``metrics`` and states, the time-history columns).  Pages, reports, plots and CSV headers
read their wording from here, so ``body_rate_deg_s.ongoing`` is "ongoing body rate |omega|
(deg/s)" everywhere.  A key the table does not know still gets a readable label (its unit read
from the name's unit suffix, group "other"), so a new output shows up before it is named here;
``tests/ui/test_labels.py`` checks that every key the engine emits *is* named.

Pure: imports only the engine's layout.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .layout import DOF_NAMES

#: Groups in the order the pages show them.
SEPARATION = "separation"
ONGOING = "ongoing body"
SPENT = "spent body"
CRITICAL = "critical points"
CLEARANCE = "envelope clearance"
RELEASE = "at spring release"
TIMING = "timing"
SITE = "separation point"
OTHER = "other"
GROUPS: tuple[str, ...] = (SEPARATION, ONGOING, SPENT, CRITICAL, CLEARANCE, RELEASE, TIMING, SITE, OTHER)
_BODY_GROUP = {"ongoing": ONGOING, "spent": SPENT}


@dataclass(frozen=True)
class Label:
    name: str  # for people, e.g. "relative velocity v_R"
    unit: str  # "m/s"; "" when dimensionless
    group: str  # one of GROUPS
    #: never negative (a norm, a distance, a time): plots start such an axis at 0, not below
    magnitude: bool = False
    symbol: str = ""  # the paper's symbol, for an axis whose title already says what it is

    @property
    def text(self) -> str:
        """Name with unit: an axis label, a table cell, a CSV header."""
        return f"{self.name} ({self.unit})" if self.unit else self.name

    @property
    def short(self) -> str:
        """Symbol (or name) with unit: the y label of one small panel of a figure."""
        s = self.symbol or self.name
        return f"{s} ({self.unit})" if self.unit else s


#: The name's unit suffix -> the unit written for people (longest suffix first).
_UNITS: tuple[tuple[str, str], ...] = (
    ("_n_per_m", "N/m"), ("_deg_s", "deg/s"), ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_kg_m2", "kg m^2"),
    ("_deg", "deg"), ("_rad", "rad"), ("_kg", "kg"), ("_mm", "mm"), ("_m", "m"), ("_s", "s"), ("_n", "N"),
)

# The 12 dof of a body (sepengine.results.dof): CG velocity and position in CBI axes, body rates
# about the yaw (r), pitch (q) and roll (p) axes, Euler angles w.r.t. LPI.
_DOF: dict[str, tuple[str, str, str]] = {  # dof -> (name, unit, symbol)
    "v_x_m_s": ("CG velocity v_x (CBI)", "m/s", "v_x"),
    "v_y_m_s": ("CG velocity v_y (CBI)", "m/s", "v_y"),
    "v_z_m_s": ("CG velocity v_z (CBI)", "m/s", "v_z"),
    "x_m": ("CG position x (CBI)", "m", "x"),
    "y_m": ("CG position y (CBI)", "m", "y"),
    "z_m": ("CG position z (CBI)", "m", "z"),
    "r_deg_s": ("yaw rate r", "deg/s", "r"),
    "q_deg_s": ("pitch rate q", "deg/s", "q"),
    "p_deg_s": ("roll rate p", "deg/s", "p"),
    "psi_deg": ("yaw angle psi (w.r.t. LPI)", "deg", "psi"),
    "theta_deg": ("pitch angle theta (w.r.t. LPI)", "deg", "theta"),
    "phi_deg": ("roll angle phi (w.r.t. LPI)", "deg", "phi"),
}
assert set(_DOF) == set(DOF_NAMES), "a dof of sepengine.layout has no label"

#: Scalar outputs (sepengine.results.outputs and the nominal report's metrics).
_SCALARS: dict[str, Label] = {
    "relative_velocity_m_s": Label("relative velocity v_R (eq 19)", "m/s", SEPARATION, True, "v_R"),
    "relative_distance_m": Label("relative distance d_R (eq 20)", "m", SEPARATION, True, "d_R"),
    "initial_distance_m": Label("initial CG distance d_R(0)", "m", SEPARATION, True),
    "gap_m": Label("gap at spring release", "m", SEPARATION),
    "interface_opening_m": Label("smallest interface opening at release", "m", SEPARATION),
    "recontact": Label("recontact (yes/no)", "", SEPARATION),
    "quarter_period_s": Label("spring quarter period t_q", "s", TIMING, True, "t_q"),
    "release_time_s": Label("spring release time", "s", TIMING, True),
    "end_time_s": Label("end time", "s", TIMING, True),
    "t_s": Label("time since separation", "s", TIMING, True, "t"),
    # the envelope clearance (issue 15): outputs, the time-history column, the nominal metrics
    "min_clearance_m": Label("minimum envelope clearance", "m", CLEARANCE, symbol="d_min"),
    "min_clearance_time_s": Label("time of minimum envelope clearance", "s", CLEARANCE, True),
    "initial_clearance_m": Label("envelope clearance at t = 0", "m", CLEARANCE),
    "envelope_clearance_m": Label("envelope clearance", "m", CLEARANCE, symbol="d"),
    "envelope.min_clearance_m": Label("minimum envelope clearance", "m", CLEARANCE, symbol="d_min"),
    "envelope.min_clearance_time_s": Label("time of minimum envelope clearance", "s", CLEARANCE, True),
    "envelope.initial_clearance_m": Label("envelope clearance at t = 0", "m", CLEARANCE),
    "envelope.margin_m": Label("clearance margin", "m", CLEARANCE, True),
    "envelope.recontact": Label("envelope recontact (clearance at or below the margin)", "", CLEARANCE),
    "envelope.evaluations": Label("envelope distance evaluations", "", CLEARANCE, True),
    "envelope.shapes.ongoing": Label("closest shape, ongoing body", "", CLEARANCE),
    "envelope.shapes.spent": Label("closest shape, spent body", "", CLEARANCE),
    "clearance_probability.probability": Label("P(envelope clearance <= margin)", "", CLEARANCE, True),
    "clearance_probability.upper": Label("P(envelope clearance <= margin), 95 % upper bound", "", CLEARANCE, True),
    "separation_point.altitude_m": Label("altitude", "m", SITE),
    "separation_point.geodetic_latitude_deg": Label("geodetic latitude", "deg", SITE),
    "separation_point.earth_longitude_deg": Label("longitude (Earth-fixed)", "deg", SITE),
}

#: Per critical pair (``clearance.<pair>.<what>`` in outputs, ``critical_points.<pair>.<what>`` in
#: the nominal metrics).
_PAIR: dict[str, tuple[str, str, bool]] = {
    "initial_m": ("clearance at t = 0", "m", True),
    "release_m": ("clearance at spring release", "m", True),
    "min_m": ("minimum clearance", "m", True),
    "min_time_s": ("time of minimum clearance", "s", True),
    "min_after_release_m": ("minimum clearance after release", "m", True),
    "min_after_release_time_s": ("time of minimum clearance after release", "s", True),
}

for _b in ("ongoing", "spent"):
    for _c in ("x", "y", "z"):
        _SCALARS[f"envelope.witness_cbi_m.{_b}.{_c}_m"] = Label(f"closest point on the {_b} body, CBI {_c}", "m",
                                                                CLEARANCE)
    for _c, _n in (("x_m", "x"), ("y_m", "y"), ("station_m", "station")):
        _SCALARS[f"envelope.witness_spent_frame_m.{_b}.{_c}"] = Label(
            f"closest point on the {_b} body, {_n} in the spent body's frame", "m", CLEARANCE)

_PAIR_KEY = re.compile(r"^(?:clearance|critical_points)\.(?P<pair>.+)\.(?P<what>[a-z_]+)$")
_PAIR_COLUMN = re.compile(r"^clearance\.(?P<pair>.+)_m$")  # a time-history column


def _suffix_unit(key: str) -> str:
    for suffix, unit in _UNITS:
        if key.endswith(suffix):
            return unit
    return ""


def fallback(key: str) -> Label:
    """The label of a key the table does not know: the key made readable, its unit from its suffix."""
    unit = _suffix_unit(key)
    suffix = next((s for s, u in _UNITS if u == unit and key.endswith(s)), "")
    stem = key[: len(key) - len(suffix)] if suffix else key
    return Label(stem.replace("_", " ").replace(".", ": "), unit, OTHER)


def lookup(key: str) -> Label | None:
    """The table's label of ``key``, or None when the table does not name it."""
    if key in _SCALARS:
        return _SCALARS[key]
    if key.startswith("at_release."):
        inner = lookup(key[len("at_release."):])
        return None if inner is None else Label(f"{inner.name} at release", inner.unit, RELEASE, inner.magnitude,
                                                inner.symbol)
    head, _, rest = key.partition(".")
    if head == "body_rate_deg_s" and rest in _BODY_GROUP:  # eq (18)
        return Label(f"{rest} body rate |omega|", "deg/s", _BODY_GROUP[rest], True, "|omega|")
    if head in _BODY_GROUP and rest in _DOF:
        name, unit, symbol = _DOF[rest]
        return Label(f"{head} {name}", unit, _BODY_GROUP[head], symbol=symbol)
    m = _PAIR_KEY.match(key)
    if m and m["what"] in _PAIR:
        name, unit, mag = _PAIR[m["what"]]
        return Label(f"{m['pair']}: {name}", unit, CRITICAL, mag)
    m = _PAIR_COLUMN.match(key)
    if m:
        return Label(f"{m['pair']}: clearance", "m", CRITICAL, True)
    return None


def label(key: str) -> Label:
    """The label of an output key (a ``fallback`` one for a key the table does not name)."""
    return lookup(key) or fallback(key)


def text(key: str) -> str:
    """``name (unit)`` of an output key."""
    return label(key).text


def group_index(key: str) -> int:
    return GROUPS.index(label(key).group)


def grouped(keys: list[str]) -> list[tuple[str, list[str]]]:
    """``keys`` split by group, groups in GROUPS order, keys in their given order within a group."""
    out: dict[str, list[str]] = {}
    for k in sorted(keys, key=group_index):  # sorted() is stable: the given order holds within a group
        out.setdefault(label(k).group, []).append(k)
    return list(out.items())


#: Result sections whose leaves are output keys after the section (and, for statistics, before a
#: moment name): how a dotted path of a whole result (the compare page) maps onto the table.  Each
#: section's words qualify the output ("" where the label says it all: a nominal run's values).
_SECTIONS: tuple[tuple[str, str], ...] = (
    ("metrics.", ""), ("final_state.", ""), ("release_state.", ""), ("nominal.", "nominal"),
    ("statistics.", ""), ("fosm.statistics.", "FOSM"), ("statistics_postprocessed.", "post-processed"),
    ("fosm.statistics_postprocessed.", "FOSM post-processed"), ("comparison.", "FOSM vs Monte Carlo"),
    ("comparison_postprocessed.", "post-processed FOSM vs Monte Carlo"),
)


def describe_path(path: str) -> tuple[Label | None, str]:
    """(label of the output, qualifier) of a dotted path into a whole run result, e.g.
    ``fosm.statistics.gap_m.upper`` -> (gap label, "FOSM upper"); (None, "") when the path is not
    an output (an engine fact, a sensitivity share, ...)."""
    for section, words in _SECTIONS:
        if not path.startswith(section):
            continue
        rest = path[len(section):]
        if section == "release_state.":
            rest = "at_release." + rest
        found = lookup(rest)
        if found is not None:
            return found, words
        head, _, moment = rest.rpartition(".")
        found = lookup(head)
        if found is not None:
            return found, f"{words} {moment}".strip()
    return None, ""


def csv_header(columns: list[str]) -> list[str]:
    """Header cells of a time-history CSV: ``name (unit) [key]``.  The key stays in the cell so a
    pipeline can still find its column (``[key]`` at the end), and no two columns share a header."""
    return [f"{text(c)} [{c}]" for c in columns]
