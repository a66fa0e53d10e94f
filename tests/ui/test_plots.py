"""Every plot kind drawn for the paper's case (nominal, FOSM, Monte Carlo of 3000 samples) and
checked on the drawn figure: titles and axis labels inside the figure, no offset or multiplier
on a tick axis, histogram axes that cover the samples and never go below 0 for a magnitude, and
axis labels taken from the label table."""

from __future__ import annotations

from typing import Any

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sepengine import labels, plots
from sepengine.analysis import AnalysisSpec, run_analysis
from sepengine.examples import jeyakumar2006

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, Any]]:
    case = jeyakumar2006()
    return {"nominal": run_analysis(case, AnalysisSpec(method="nominal")),
            "fosm": run_analysis(case, AnalysisSpec(method="fosm")),
            "montecarlo": run_analysis(case, AnalysisSpec(method="montecarlo", samples=3000, seed=7))}


def _figures(results: dict[str, dict[str, Any]]) -> list[tuple[str, Figure]]:
    nom, fosm, mc = results["nominal"], results["fosm"], results["montecarlo"]
    figs = [(f"run.{n}", fn(nom, "0123abcd (nominal)")) for n, fn in plots.RUN_PLOTS.items()]
    for o in plots.MAIN_OUTPUTS:
        figs.append((f"fosm.sensitivity.{o}", plots.sensitivity(fosm, o, "0123abcd (fosm)")))
        figs.append((f"mc.sensitivity.{o}", plots.sensitivity(mc, o, "0123abcd (montecarlo)")))
        figs.append((f"mc.histogram.{o}", plots.histogram(mc, o, "0123abcd (montecarlo)")))
    series = [("jeyakumar2006 / 0123abcd (nominal)", nom["timeseries"]),
              ("stiffer springs / 4567cdef (nominal)", nom["timeseries"])]
    figs += [(f"compare.{n}", fn(series)) for n, fn in plots.COMPARE_PLOTS.items()]
    return figs


def _drawn(fig: Figure) -> Any:
    canvas = FigureCanvasAgg(fig)
    canvas.draw()  # runs the constrained layout, as savefig does
    return canvas.get_renderer()


def test_every_title_and_axis_label_lies_inside_its_figure(results: dict[str, dict[str, Any]]) -> None:
    for name, fig in _figures(results):
        renderer = _drawn(fig)
        box = fig.bbox
        texts = [fig._suptitle] if fig._suptitle is not None else []  # no public getter of the suptitle
        for ax in fig.axes:
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
        for t in texts:
            if not t.get_text():
                continue
            ext = t.get_window_extent(renderer)
            assert box.x0 - 0.5 <= ext.x0 and ext.x1 <= box.x1 + 0.5, (name, t.get_text(), ext, box)
            assert box.y0 - 0.5 <= ext.y0 and ext.y1 <= box.y1 + 0.5, (name, t.get_text(), ext, box)
        assert any(t.get_text() for t in texts), name


def test_no_axis_has_an_offset_or_a_multiplier(results: dict[str, dict[str, Any]]) -> None:
    for name, fig in _figures(results):
        _drawn(fig)
        for ax in fig.axes:
            for axis in (ax.xaxis, ax.yaxis):
                assert axis.get_offset_text().get_text() == "", (name, axis.get_offset_text().get_text())


def test_attitude_ticks_read_as_the_angle_itself(results: dict[str, dict[str, Any]]) -> None:
    """The pitch angle is about 142.18 deg and moves by hundredths: its tick labels must say 142.18,
    not 0.005 beside a '+1.4218e2' offset."""
    fig = plots.attitude(results["nominal"])
    _drawn(fig)
    theta = results["nominal"]["timeseries"]["ongoing.theta_deg"]
    ax = next(a for a in fig.axes if a.get_ylabel().startswith("theta"))
    ticks = [float(t.get_text().replace("\u2212", "-")) for t in ax.get_yticklabels() if t.get_text()]
    assert ticks and all(abs(v - theta[0]) < 1.0 for v in ticks), ticks


def test_histogram_axes_cover_the_samples_and_start_at_zero_for_magnitudes(
        results: dict[str, dict[str, Any]]) -> None:
    mc = results["montecarlo"]
    for o in plots.MAIN_OUTPUTS:
        ax = plots.histogram(mc, o).axes[0]
        lo, hi = ax.get_xlim()
        h = mc["histograms"][o]
        filled = [i for i, c in enumerate(h["counts"]) if c > 0]
        assert lo <= h["edges"][filled[0]] and h["edges"][filled[-1] + 1] <= hi, (o, lo, hi)
        if labels.label(o).magnitude:
            assert lo >= 0.0, (o, lo)
        span = h["edges"][filled[-1] + 1] - h["edges"][filled[0]]
        assert hi - lo <= 2.0 * span, (o, "the axis is clipped to the data, not to the FOSM-laid bins")


def test_axis_labels_come_from_the_label_table(results: dict[str, dict[str, Any]]) -> None:
    mc = results["montecarlo"]
    for o in plots.MAIN_OUTPUTS:
        assert plots.histogram(mc, o).axes[0].get_xlabel() == labels.text(o)
        assert labels.text(o) in plots.sensitivity(mc, o).axes[0].get_title()
    fig = plots.velocity(results["nominal"])
    assert fig.axes[0].get_ylabel() == labels.text("relative_velocity_m_s")
    assert fig.axes[0].get_xlabel() == labels.text("t_s")
    rates = plots.body_rates(results["nominal"])
    assert [a.get_ylabel() for a in rates.axes[::2]] == ["r (deg/s)", "q (deg/s)", "p (deg/s)"]


def test_a_long_title_is_wrapped_not_cut(results: dict[str, dict[str, Any]]) -> None:
    """A case with a long name still has its whole title on the figure (wrapped on more lines)."""
    long = {**results["montecarlo"], "case": "a separation case with a rather long descriptive name " * 2}
    fig = plots.sensitivity(long, "body_rate_deg_s.ongoing", "0123abcd (montecarlo)")
    renderer = _drawn(fig)
    title = fig.axes[0].title
    assert title.get_text().count("\n") >= 2
    assert "".join(title.get_text().split()) == "".join(
        f"variance shares of {labels.text('body_rate_deg_s.ongoing')} {long['case']} - run 0123abcd (montecarlo)"
        .split())
    ext = title.get_window_extent(renderer)
    assert fig.bbox.x0 <= ext.x0 and ext.x1 <= fig.bbox.x1
