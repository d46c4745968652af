"""Report metrics against known answers and the PNG figures from synthetic survey data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from palpate.app import report
from palpate.app import error_maps
from palpate.app import surface_figures


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_angle_between_known_answers():
    a = np.array([[0, 0, 1.0], [0, 0, 1.0], [1.0, 0, 0]])
    b = np.array([[0, 0, 1.0], [0, math.sin(0.01), math.cos(0.01)], [-1.0, 1e-9, 0]])
    np.testing.assert_allclose(report.angle_between_deg(a, b),
                               [0.0, math.degrees(0.01), 180.0], atol=1e-6)


def test_contact_metrics():
    p = np.zeros((3, 3))
    n_true = np.tile([0, 0, 1.0], (3, 1))
    n = np.array([[0, 0, 1.0], rot_y(math.radians(2))[:, 2], rot_y(math.radians(-4))[:, 2]])
    p_true = p + np.array([[0, 0, 0.001], [0, 0, -0.002], [0.003, 0.004, 0]])
    m = report.contact_metrics(p, n, p_true, n_true)
    assert m["normal_error_deg"]["median"] == pytest.approx(2.0, abs=1e-9)
    assert m["normal_error_deg"]["max"] == pytest.approx(4.0, abs=1e-9)
    assert m["position_error_mm"]["max"] == pytest.approx(5.0, abs=1e-9)
    assert m["position_error_mm"]["vertical_max"] == pytest.approx(2.0, abs=1e-9)
    # The true normals are +z: the distance from the tangent plane is the vertical offset.
    assert m["tangent_plane_distance_mm"]["max"] == pytest.approx(2.0, abs=1e-9)
    assert m["tangent_plane_distance_mm"]["median"] == pytest.approx(1.0, abs=1e-9)


def test_surface_errors_known_offset_and_coverage():
    def truth(x, y):
        return 0.01 + 0.1 * x

    def est(x, y):
        return np.where(x < 0.15, truth(x, y) + 0.0005, np.nan)
    e = report.surface_errors(est, truth, (0.10, -0.02, 0.20, 0.02), n=21)
    assert e["rmse_mm"] == pytest.approx(0.5, abs=1e-9)
    assert e["max_mm"] == pytest.approx(0.5, abs=1e-9)
    assert e["below_fraction"] == 0.0
    assert e["coverage"] == pytest.approx(10 / 21, abs=1e-9)


def test_write_metrics_nan_as_null(tmp_path):
    report.write_metrics(tmp_path / "m.json", {"a": float("nan"), "b": np.float64(1.5),
                                               "c": [np.int64(2)], "d": np.bool_(True)})
    assert json.loads((tmp_path / "m.json").read_text()) == {"a": None, "b": 1.5, "c": [2],
                                                             "d": True}


def synthetic_line():
    """Five probes of a line: barometer presses, IMU vibrating while moving, an x-z path."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 30.0, 0.01)
    ct = 4.0 + 5.0 * np.arange(5)                      # record times
    press = np.zeros_like(t, dtype=bool)
    for c in ct:
        press |= (t > c - 1.0) & (t < c)
    moving = ~press
    accel = np.column_stack([0.3 * moving * np.sin(40 * t) + rng.normal(0, 0.02, len(t)),
                             np.zeros_like(t), np.full_like(t, 9.81)])
    gyro = np.column_stack([0.2 * moving * np.sin(33 * t), np.zeros_like(t), np.zeros_like(t)])
    x = 0.12 + 0.02 * np.clip((t - 1.0) / 5.0, 0, 4)
    z = 0.05 - 0.02 * press
    streams = {
        "barometer": {"t": t, "pressure_kPa": 101.3 + 2.0 * press + rng.normal(0, 0.05, len(t))},
        "imu": {"t": t, "accel_S": accel, "gyro_S": gyro, "mag_S": np.zeros((len(t), 3))},
        "arm": {"t": t, "p_WE": np.column_stack([x, 0 * t, z])},
    }
    return streams, ct, t


def test_plots_written(tmp_path):
    streams, ct, t = synthetic_line()
    paths = report.plot_line_signals(tmp_path, streams, ct)
    pitch_S = 10 * np.sin(t / 3)
    paths += report.plot_path_and_pitch(tmp_path, streams, ct, np.full_like(t, 90.0), pitch_S,
                                        pitch_S + 0.5)
    xs, ys = np.meshgrid(np.linspace(0.12, 0.2, 3), np.linspace(-0.04, 0.04, 3), indexing="ij")
    zs = 0.03 + 0.05 * (xs - 0.16) ** 2 * 50
    P = np.stack([xs, ys, zs], axis=-1)
    nets = P[None]                                     # one patch
    p_W = P[::2, ::2].reshape(-1, 3)
    n_W = np.tile([0, 0, 1.0], (len(p_W), 1))
    paths.append(surface_figures.plot_markers(tmp_path, p_W, n_W, nets))
    paths.append(surface_figures.plot_patches(tmp_path, nets, p_W))
    assert [p.name for p in paths] == [
        "fig5_3_barometer.png", "fig5_4_accelerometer.png", "fig5_5_gyroscope.png",
        "fig5_6_translation.png", "fig5_7_orientation.png", "fig5_8_markers.png",
        "fig5_9_estimation.png"]
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_pitch_deg():
    R = np.stack([rot_y(math.radians(a)) for a in (-30, 0, 45)])
    np.testing.assert_allclose(report.pitch_deg(R), [-30, 0, 45], atol=1e-9)


def test_probe_errors_separate_the_pad_normal_from_the_estimate():
    # The truth surface as its own estimate: the estimate's errors are zero while the raw
    # normals, turned 2 degrees about y (perpendicular to the normal), are 2 degrees off; a
    # 0.3 mm lift shows as the bias.
    from types import SimpleNamespace

    from palpate.app.survey_metrics import probe_errors

    f = lambda x, y: 0.01 + 0.1 * x       # noqa: E731
    nrm = np.array([-0.1, 0.0, 1.0]) / np.linalg.norm([-0.1, 0.0, 1.0])
    truth = SimpleNamespace(height=f, normal=lambda x, y: np.tile(nrm, (np.size(x), 1)))
    lifted = SimpleNamespace(height=lambda x, y: f(x, y) + 3e-4, normal_at=truth.normal)
    p = np.array([[0.1, 0.0, f(0.1, 0.0)], [0.2, 0.05, f(0.2, 0.05)]])
    a = np.radians(2.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    n = np.tile(R @ nrm, (2, 1))
    e = probe_errors(lifted, truth, p, n)
    assert e["raw_normal_error_deg"]["median"] == pytest.approx(2.0, abs=1e-6)
    assert e["estimate_normal_error_deg"]["max"] == pytest.approx(0.0, abs=1e-5)
    assert e["estimate_height_error_mm"]["mean"] == pytest.approx(0.3, abs=1e-9)


# ---- error and std maps (figures a person reads: checked as images) ---------------------------
def grid_contacts(surface, region, lines=4, points=4, noise_m=0.0, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.linspace(region[0], region[2], points)
    ys = np.linspace(region[1], region[3], lines)
    X, Y = np.meshgrid(xs, ys)          # rows: lines (y), columns: index along x
    x, y = X.ravel(), Y.ravel()
    p = np.column_stack([x, y, surface.height(x, y) + rng.normal(0, noise_m, x.size)])
    n = np.asarray(surface.normal(x, y)).reshape(-1, 3)
    lines_, idx = np.divmod(np.arange(x.size), points)
    return p, n, lines_, idx


@pytest.fixture(scope="module")
def peak_estimates():
    from palpate.models.surfaces import get_surface
    from palpate.systems.surface_estimator import estimate_from_arrays

    surface = get_surface("convex_peak")
    region = (0.125, -0.025, 0.175, 0.025)
    p, n, lines, idx = grid_contacts(surface, region, noise_m=2e-4)
    return surface, region, p, {m: estimate_from_arrays(p, n, lines, idx, method=m)
                                for m in ("gp", "thesis-highest")}


def test_error_fields_against_known_truth(peak_estimates):
    surface, region, p, est = peak_estimates
    f = error_maps.error_fields(est["gp"], region, surface=surface, n=31)
    X, Y = np.meshgrid(f["xs"], f["ys"], indexing="ij")
    np.testing.assert_allclose(f["height_error_m"],
                               est["gp"].height(X, Y) - surface.height(X, Y), atol=1e-15)
    # The truth as its own estimate: no error anywhere.
    class Exact:
        method = "exact"
        height = staticmethod(surface.height)
        normal_at = staticmethod(surface.normal)

    g = error_maps.error_fields(Exact(), region, surface=surface, n=11)
    assert np.nanmax(np.abs(g["height_error_m"])) == 0.0
    assert np.nanmax(g["normal_error_deg"]) < 1e-5
    # GP std, in metres: the estimate's own std on the grid, and it grows away from the
    # contacts (20 mm beyond the probed region it exceeds every value at the contacts).
    np.testing.assert_allclose(f["std_m"], est["gp"].std(X, Y), atol=1e-15)
    wide = (region[0] - 0.02, region[1] - 0.02, region[2] + 0.02, region[3] + 0.02)
    w = error_maps.error_fields(est["gp"], wide, n=11)
    assert w["std_m"][0, 0] > 2 * np.max(est["gp"].std(p[:, 0], p[:, 1]))
    # Without std (the thesis patches) and without truth (the real arm).
    h = error_maps.error_fields(est["thesis-highest"], region)
    assert h["std_m"] is None and h["height_error_m"] is None


def figure_pixels(fig, dpi=100):
    """Render fig without cropping: (RGB image, data->pixel function per axes)."""
    import io

    from PIL import Image

    fig.set_dpi(dpi)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    img = np.asarray(Image.open(buf).convert("RGB")).astype(int)
    h = img.shape[0]

    def to_px(ax, xy):
        d = ax.transData.transform(xy)
        return np.column_stack([d[:, 0], h - d[:, 1]]).round().astype(int)
    return img, to_px


@pytest.mark.slow
@pytest.mark.parametrize("method,truth,panels", [("gp", True, 3), ("thesis-highest", True, 3),
                                                 ("gp", False, 1),
                                                 ("thesis-highest", False, 1)])
def test_error_map_images(tmp_path, peak_estimates, method, truth, panels):
    surface, region, p, est = peak_estimates
    fields = error_maps.error_fields(est[method], region, surface=surface if truth else None)
    fig = error_maps.error_maps_figure(fields, p)
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(axes) == panels
    labels = [b.get_ylabel() for b in bars]
    want = (["height error, estimate - truth [mm]", "normal error [deg]"] if truth else [])
    if method == "gp":
        want.append("estimate std (GP posterior) [mm]")
    assert labels == want                        # every colour scale labelled, with its unit
    for bar in bars:
        ticks = [t for t in bar.get_yticks() if bar.get_ylim()[0] <= t <= bar.get_ylim()[1]]
        assert len(ticks) >= 3                   # a readable scale, not one tick
    if truth:                                    # the height error scale is symmetric about 0
        lo, hi = bars[0].get_ylim()
        assert lo == pytest.approx(-hi) and hi > 0
    if method != "gp":
        texts = " ".join(t.get_text() for t in axes[-1].texts)
        assert "no std" in texts and method in texts
    img, to_px = figure_pixels(fig)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50     # not blank
    for ax in axes:
        (dots,) = [c for c in ax.collections if c.get_label() == "probe points"]
        np.testing.assert_allclose(dots.get_offsets(), p[:, :2] * 1e3)
        # Each probe point is drawn: its pixel is the marker's black.
        px = to_px(ax, p[:, :2] * 1e3)
        centre = img[px[:, 1], px[:, 0]]
        assert np.all(centre.max(axis=1) < 60), centre
        if ax.images:                            # the map itself fills the region with colour
            data = ax.images[0].get_array()
            assert np.isfinite(data).mean() > 0.8
    report._plt().close(fig)
    path = error_maps.plot_error_maps(tmp_path, est[method], region, p,
                                  surface=surface if truth else None)
    assert path.name == ("error_maps.png" if truth else "std_map.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_colors_follow_the_figure_scale():
    fields = {"height_error_m": np.array([[-0.002, 0.0, 0.001]]), "normal_error_deg": None,
              "std_m": None}
    scale = error_maps.map_scales(fields)["height_error_m"]
    assert scale[1:3] == (-2.0, 2.0)
    rgb = error_maps.colors_for([-0.002, 0.0, 0.002, np.nan], scale)
    assert rgb[0, 2] > rgb[0, 0] and rgb[2, 0] > rgb[2, 2]     # blue below, red above truth
    assert np.all(rgb[1] > 0.9)                                  # white at zero error
    np.testing.assert_allclose(rgb[3], 0.6)                      # grey where undefined


# ---- issue 29: figures that tell the truth ----------------------------------------------------
def test_line_window_holds_only_its_own_probes():
    """With the phase log, a line's window starts where the move onto its first point starts
    and ends where the retract after its last record ends: the neighbours' probes are outside."""
    from palpate.systems.probe_state import Phase

    t = np.arange(0.0, 30.0, 0.01)
    code = np.full(len(t), Phase.MOVE.code)
    # Probes of three lines: (t_contact, t_record); a press and dwell from each contact to its
    # record, a retract for 0.3 s after it, moves in between.
    lines = {0: [(2.0, 2.6), (4.0, 4.6)], 1: [(8.0, 8.6), (10.0, 10.6)],
             2: [(14.0, 14.6), (16.0, 16.6)]}
    for probes in lines.values():
        for tc, tr in probes:
            code[(t >= tc - 0.5) & (t < tc)] = Phase.DESCEND.code
            code[(t >= tc) & (t < tr)] = Phase.DWELL.code
            code[(t >= tr) & (t < tr + 0.3)] = Phase.RETRACT.code
    hold = (Phase.PRESS.code, Phase.DWELL.code, Phase.RETRACT.code)
    t0, t1 = report.line_window(lines[1], phase=(t, code), move_code=Phase.MOVE.code,
                                hold_codes=hold)
    assert 4.6 + 0.3 - 0.011 <= t0 <= 8.0 - 0.5     # after line 0's last retract, before line 1
    assert t0 == pytest.approx(4.9, abs=0.011)
    assert t1 == pytest.approx(10.9, abs=0.011)     # line 1's last retract ends
    assert t1 < 14.0 - 0.5                          # line 2 not started
    # Without the phase log: from the probes alone.
    t0, t1 = report.line_window(lines[1])
    assert t0 == pytest.approx(8.0 - report.LINE_LEAD_S) and t1 == pytest.approx(
        10.6 + report.LINE_TAIL_S)


def test_robust_limits_leave_a_spike_off_scale():
    rng = np.random.default_rng(4)
    y = rng.normal(0.0, 1.0, 1000)
    y[500:504] = -108.0                             # a lift-off burst of 4 samples
    lo, hi = report.robust_limits(y)
    assert -5.0 < lo < -2.0 and 2.0 < hi < 5.0      # set by the trace, not the spike
    plt = report._plt()
    fig, ax = plt.subplots()
    n = report._robust_plot(ax, np.arange(1000) * 0.01, y, "deg/s")
    assert n >= 4 and ax.get_ylim() == pytest.approx((lo, hi))
    assert "off scale" in ax.get_legend().get_texts()[0].get_text()
    assert "-108" in ax.get_legend().get_texts()[0].get_text()
    plt.close(fig)


def test_markers_at_true_scale_and_estimate_states_exaggeration():
    plt = report._plt()
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    pts = np.array([[0.0, 0.0, 0.0], [50.0, 40.0, 10.0]])
    assert surface_figures._frame_3d(ax, pts) == 1.0
    (x0, x1), (y0, y1), (z0, z1) = ax.get_xlim(), ax.get_ylim(), ax.get_zlim()
    box = ax.get_box_aspect()
    # One scale on x, y and z: the box's sides are in the ratio of the axes' spans.
    assert box[2] / box[0] == pytest.approx((z1 - z0) / (x1 - x0), rel=1e-6)
    assert x0 < 0.0 and x1 > 50.0 and y0 < 0.0 and y1 > 40.0   # border points inside
    factor = surface_figures._frame_3d(ax, pts, exaggerate_to=0.5)
    assert factor > 1.5 and f"{factor:.1f}x" in surface_figures._z_label(factor)
    plt.close(fig)


def test_estimate_figure_of_the_reported_estimate_with_truth(tmp_path, peak_estimates):
    surface, region, p, est = peak_estimates
    path = surface_figures.plot_estimate(tmp_path, est["gp"], region, p, truth=surface,
                                         rmse_mm=0.37)
    assert path.name == "fig5_9_estimation.png" and path.stat().st_size > 20_000


@pytest.mark.parametrize("region", [(0.14, -0.03, 0.16, 0.03), (0.10, -0.02, 0.22, 0.02),
                                    (0.125, -0.025, 0.175, 0.025)])
def test_error_maps_fill_any_region_with_readable_ticks(peak_estimates, region):
    """Narrow (20 x 60 mm), wide (120 x 40 mm) and square regions: each panel keeps the
    region's aspect and fills most of its axes box, and no two x tick labels overlap."""
    surface, _, p, est = peak_estimates
    fields = error_maps.error_fields(est["gp"], region, surface=surface, n=21)
    fig = error_maps.error_maps_figure(fields, p)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(axes) == 3
    x_span, y_span = (region[2] - region[0]), (region[3] - region[1])
    for ax in axes:
        box = ax.get_window_extent(renderer)
        # Equal scales: pixels per mm alike on x and y.
        sx = box.width / np.ptp(ax.get_xlim())
        sy = box.height / np.ptp(ax.get_ylim())
        assert sx == pytest.approx(sy, rel=0.02)
        # The panel is not a sliver in a wide white cell: at least 1.2 in on its short side.
        assert min(box.width, box.height) / fig.dpi >= 1.2
        labels = [t.get_window_extent(renderer) for t in ax.get_xticklabels()
                  if t.get_text() and ax.get_xlim()[0] <= t.get_position()[0] <= ax.get_xlim()[1]]
        assert len(labels) >= 2
        for a, b in zip(labels, labels[1:]):
            assert a.x1 < b.x0, "x tick labels run together"
    if x_span > 2 * y_span:                           # stacked: one column
        xs = {round(ax.get_position().x0, 3) for ax in axes}
        assert len(xs) == 1
    report._plt().close(fig)
