"""Notebook-friendly results (issue 11.5): compact reprs, HTML tables, xarray / pandas views, plots, SALib objects."""

from __future__ import annotations

import subprocess
import sys

import matplotlib
import numpy as np
import pytest

import fwsens
from fwsens.analysis import adjoint as ad
from fwsens.analysis import frequency, metrics
from fwsens.analysis.global_sensitivity import propagate
from fwsens.model.inputs import StepSteer
from fwsens.simulation.results import to_dataset

matplotlib.use("Agg")
STEER = StepSteer()
REPR_MAX = 250


@pytest.fixture(scope="module")
def result(model):
    return fwsens.simulate(model, {"m": 1400.0}, speed_kmh=80, steer=STEER, method="exact")


@pytest.fixture(scope="module")
def batch(model, nominal):
    P = nominal * np.array([[1.0], [1.1], [0.9]])
    return fwsens.simulate_batch(model, P, np.array([60.0, 80.0, 100.0]), STEER, 3.0)


def _one_line(text: str) -> None:
    assert "\n" not in text and len(text) <= REPR_MAX, text


def test_result_repr_is_one_short_line_naming_model_method_speed(result):
    text = repr(result)
    _one_line(text)
    for part in ("bicycle_fws", "exact", "80 km/h", "n_t 301", "beta, r", "m, I, Kf", "rtol", "atol"):
        assert part in text
    assert str(result) == text


def test_variant_in_repr(model):
    variant = next(v for v in model.variants if v)
    res = fwsens.simulate(model.with_variant(variant), speed_kmh=40, steer=STEER, method="exact")
    assert f"variant {variant}" in repr(res) and f"variant {variant}" in repr(res.model)


def test_html_reprs_are_small_tables(model, result, batch):
    for obj in (model, result, batch):
        page = obj._repr_html_()
        assert "<table" in page and "</table>" in page and len(page) < 6000
    assert "kg m^2" in model._repr_html_() and "1400" in result._repr_html_()
    from fwsens import _display

    assert "&lt;state&gt;" in _display.table("t", [("<state>", "a & b")]) and "<state>" not in _display.table("t", [])


def test_model_and_batch_repr(model, batch):
    _one_line(repr(model))
    assert repr(model).startswith("<fwsens.Model bicycle_fws") and "linear" in repr(model)
    text = repr(batch)
    _one_line(text)
    assert "3 vehicles" in text and "[60, 100] km/h" in text


def test_analysis_result_reprs(model):
    ms = metrics.steady_state_metrics(model, None, 80)
    tr = metrics.transient_metrics(fwsens.simulate(model, speed_kmh=80, steer=STEER, method="exact"))
    fr = frequency.frequency_response(model, None, 80, np.linspace(0, 30, 200))
    objs = [*ms.values(), *tr.values(), fr, frequency.yaw_resonance(model, None, 80),
            frequency.frequency_products(model, None, [40.0, 80.0], np.linspace(0, 30, 50)),
            ad.adjoint_gradient(ad.synthetic(500), ad.Objective(np.eye(2), np.zeros(2)), STEER, 3.0, 300),
            propagate(model, None, {"m": 13.0}, speed_kmh=80, steer=STEER)]
    for obj in objs:
        _one_line(repr(obj))
        assert "<table" in obj._repr_html_()
    assert "yaw_rate_gain" in repr(ms["yaw_rate_gain"]) and "1/s" in repr(ms["yaw_rate_gain"])


def test_to_dataframe_round_trip(result):
    df = result.to_dataframe()
    assert list(df.columns) == ["time", "state", "parameter", "value", "normalized"]
    n_t, n_z, n_b = result.sensitivities.shape
    assert len(df) == n_t * n_z * n_b
    np.testing.assert_array_equal(df["value"].to_numpy().reshape(n_t, n_z, n_b), result.sensitivities)
    np.testing.assert_array_equal(df["normalized"].to_numpy().reshape(n_t, n_z, n_b), result.normalized())
    piv = df.pivot_table(index="time", columns=["state", "parameter"], values="value")
    np.testing.assert_array_equal(piv[("r", "Kf")].to_numpy(), result.sensitivity("r", "Kf"))
    np.testing.assert_allclose(result.to_dataframe(0.1)["normalized"], 10 * df["normalized"], rtol=1e-14)
    with pytest.raises(ValueError, match="fraction"):
        result.to_dataframe("x")  # type: ignore[arg-type]


def test_to_xarray_round_trip_and_cf_attrs(result, model):
    ds = result.to_xarray()
    assert dict(ds.sensitivities.sizes) == {"time": 301, "state": 2, "parameter": 6}
    assert float(ds.speed_kmh) == 80.0
    np.testing.assert_array_equal(ds.states.values, result.states)
    np.testing.assert_array_equal(ds.sensitivities.values, result.sensitivities)
    np.testing.assert_array_equal(ds.normalized.values, result.normalized())
    np.testing.assert_array_equal(ds.r.values, result.state("r"))
    assert ds.m.attrs == {"units": "kg", "long_name": "vehicle mass"} and float(ds.m) == 1400.0
    for q in model.states:
        assert ds[q.name].attrs == {"units": q.unit, "long_name": q.description}
    assert ds.time.attrs["units"] == "s" and ds.speed_kmh.attrs["units"] == "km/h"
    assert ds.steer.attrs["units"] == "rad"
    for name in ("states", "sensitivities", "normalized", "time", "state", "parameter", "value"):
        assert "long_name" in ds[name].attrs, name
    # mixed units are listed, never a wrong single unit
    assert "units" not in ds.states.attrs and "r: rad/s" in ds.states.attrs["units_by_state"]
    assert "dr/dI: (rad/s)/(kg m^2)" in ds.sensitivities.attrs["units_by_element"]
    assert "state_unit" not in ds.coords  # units are attributes now, no side coordinates
    assert ds.attrs["model"] == "bicycle_fws" and ds.attrs["method"] == "exact"


def test_netcdf_keeps_cf_attrs(result, tmp_path):
    import xarray as xr

    path = tmp_path / "r.nc"
    result.to_xarray().to_netcdf(path, engine="scipy")
    with xr.open_dataset(path, engine="scipy") as back:
        assert back.r.attrs["units"] == "rad/s" and back.Kf.attrs["units"] == "N/rad"
        np.testing.assert_array_equal(back.sensitivities.values, result.sensitivities)


def test_batch_to_dataset(batch, model):
    ds = batch.to_dataset()
    assert ds.sensitivities.dims == ("sample", "time", "state", "parameter")
    assert ds.states.dims == ("sample", "time", "state")
    assert ds.speed_kmh.dims == ("sample",) and ds.m.dims == ("sample",)
    np.testing.assert_array_equal(ds.speed_kmh.values, batch.speeds_kmh)
    np.testing.assert_array_equal(np.stack([ds[n].values for n in model.parameter_names], axis=1), batch.params)
    np.testing.assert_array_equal(ds.sensitivities.values, batch.sensitivities)
    np.testing.assert_allclose(ds.normalized.isel(sample=1).values,
                               0.01 * batch.sensitivities[1] * batch.params[1], rtol=1e-15)
    assert ds.lf.attrs["units"] == "m" and ds.speed_kmh.attrs["units"] == "km/h"
    assert to_dataset(batch).identical(ds)


def test_scalar_speed_batch_to_dataset(model, nominal):
    b = fwsens.simulate_batch(model, np.tile(nominal, (2, 1)), 80.0, STEER, 1.0)
    ds = b.to_dataset()
    np.testing.assert_array_equal(ds.speed_kmh.values, [80.0, 80.0])


def test_to_dataset_refuses_a_single_result(result):
    with pytest.raises(ValueError, match="to_xarray"):
        to_dataset(result)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="non-empty"):
        to_dataset([])


def test_plot_returns_labelled_axes(result):
    import matplotlib.pyplot as plt

    axes = result.plot()
    assert isinstance(axes, np.ndarray) and len(axes) == 2
    assert axes[0].get_ylabel() == "beta [rad]"
    assert axes[0].get_title(loc="left") == "beta: side-slip angle at the centre of gravity"
    assert axes[0].get_xlabel() == "" and axes[1].get_xlabel() == "time [s]" and "[rad/s]" in axes[1].get_ylabel()
    ax = result.plot(kind="sensitivities", states="r", parameters=["Kf", "Kr"])  # one unit: SI sensitivities
    assert isinstance(ax, matplotlib.axes.Axes) and ax.get_ylabel() == "dr/db [rad/s / (N/rad)]"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["dr/dKf [rad/s / (N/rad)]", "dr/dKr [rad/s / (N/rad)]"]
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), result.sensitivity("r", "Kf"))
    mixed = result.plot(kind="sensitivities", states="r", parameters=["m", "I"])  # rad/s/kg beside rad/s/(kg m^2)
    assert "normalized, the design variables' units differ (kg, kg m^2)" in mixed.get_title(loc="left")
    np.testing.assert_allclose(mixed.lines[1].get_ydata(), result.normalized()[:, 1, 1], rtol=0, atol=0)
    _, mine = plt.subplots()
    assert result.plot(ax=mine, kind="normalized", states=["beta"]) is mine
    assert mine.get_ylabel() == "change of beta [rad]" and len(mine.get_legend().get_texts()) == 6
    assert mine.get_xlabel() == "time [s]"  # the caller's own Axes: labelled, nothing else touched
    with pytest.raises(ValueError, match="kind"):
        result.plot(kind="phase")
    with pytest.raises(ValueError, match="states"):
        result.plot(states="psi")
    with pytest.raises(ValueError, match="one Axes per state"):
        result.plot(ax=mine)
    plt.close("all")


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 - 0.5 and b.x0 < a.x1 - 0.5 and a.y0 < b.y1 - 0.5 and b.y0 < a.y1 - 0.5


@pytest.mark.parametrize("name", ["bicycle_fws", "bicycle_nonlinear", "bicycle_transient"])
@pytest.mark.parametrize("kind", ["states", "sensitivities", "normalized"])
def test_plot_labels_fit_their_axes_and_overlap_nothing(name, kind):
    """Measured on the drawn figure: each y-label within its panel's height, and no two labels, titles or legends
    (of any panel) share a pixel; the figure holds them all (the failures of the long y-labels before)."""
    import matplotlib.pyplot as plt

    res = fwsens.simulate(name, speed_kmh=80, steer=StepSteer(), t=1.0, n_out=51)
    axes = np.atleast_1d(res.plot(kind=kind))
    fig = axes[0].figure
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    page = fig.bbox
    boxes = [("suptitle", fig._suptitle.get_window_extent(r))]  # noqa: SLF001 (no public getter)
    for k, a in enumerate(axes):
        panel = a.get_window_extent(r)
        ylabel = a.yaxis.label.get_window_extent(r)
        assert ylabel.y0 >= panel.y0 - 1 and ylabel.y1 <= panel.y1 + 1, (k, a.get_ylabel())
        boxes += [(f"ylabel {k}", ylabel), (f"title {k}", a.title.get_window_extent(r)),
                  (f"title-left {k}", a._left_title.get_window_extent(r))]  # noqa: SLF001
        if a.get_xlabel():
            boxes.append((f"xlabel {k}", a.xaxis.label.get_window_extent(r)))
        if a.get_legend() is not None:
            boxes.append((f"legend {k}", a.get_legend().get_window_extent(r)))
        boxes.append((f"panel {k}", panel))
    boxes = [(what, b) for what, b in boxes if b.width > 0 and b.height > 0]
    for what, b in boxes:
        assert b.x0 >= page.x0 - 1 and b.x1 <= page.x1 + 1 and b.y0 >= page.y0 - 1 and b.y1 <= page.y1 + 1, what
    for i, (wa, a) in enumerate(boxes):
        for wb, b in boxes[i + 1:]:
            assert not _overlap(a, b), (wa, wb)
    plt.close(fig)


def test_import_does_not_load_matplotlib():
    code = "import sys, fwsens; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_global_indices_are_salib_results(model):
    pytest.importorskip("SALib")
    from SALib.util.results import ResultDict

    from fwsens.analysis import global_sensitivity as gs

    prob = gs.problem(model)
    mor = gs.morris(model, prob, speed_kmh=80, steer=STEER, trajectories=10)
    raw = mor.to_salib()
    assert isinstance(raw, ResultDict) and list(raw["names"]) == list(prob["names"])
    np.testing.assert_array_equal(raw["mu_star"], mor.values["mu_star"])  # existing attributes still work
    df = mor.to_df()
    assert list(df.index) == list(prob["names"]) and "mu_star" in df.columns
    assert isinstance(mor.plot(), matplotlib.axes.Axes)
    sob = gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=32)
    frames = sob.to_df()
    assert isinstance(frames, list) and "S1" in frames[1].columns  # SALib's total, first, second order
    assert "S2" in sob.to_salib()
    for idx, method in ((mor, "morris"), (sob, "sobol")):
        _one_line(repr(idx))
        assert method in repr(idx) and "r_final" in repr(idx) and "<table" in idx._repr_html_()
    handmade = gs.Indices(("m",), {"S1": np.array([0.5])}, 10)
    assert isinstance(handmade.to_salib(), ResultDict) and handmade.to_df().loc["m", "S1"] == 0.5
    import matplotlib.pyplot as plt

    plt.close("all")
