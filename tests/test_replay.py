"""The Meshcat replay: overlays, a self-contained HTML file, and a render in headless Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from palpate.io.replay import (add_survey_overlays, control_points_of, frame_region, make_meshcat,
                            write_replay)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# Software WebGL that always renders headless (docs: /work/shared notes of 2026-12-25: with
# --disable-gpu the page never rendered in some runs, even on a quiet machine).
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
                  "--use-angle=swiftshader", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=800,600"]
#: A render's wall-clock limit on a quiet machine [s] (it takes about 10 s there).
RENDER_TIMEOUT_S = 120.0


def render_timeout_s(base_s: float = RENDER_TIMEOUT_S) -> float:
    """The wall-clock limit of one headless render: ``base_s`` on a quiet machine, scaled by the
    load per core (at load 16 on 2 cores a render took about 2 minutes), at most 20 minutes."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = 0.0
    return min(1200.0, base_s * max(1.0, load / (os.cpu_count() or 1)))


def synthetic_scene():
    xs, ys = np.meshgrid(np.linspace(0.125, 0.175, 3), np.linspace(-0.025, 0.025, 3),
                         indexing="ij")
    zs = 0.03 + 0.2 * (xs - 0.15) ** 2
    net = np.stack([xs, ys, zs], axis=-1)[None]
    p = net[0, ::2, ::2].reshape(-1, 3)
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    verts = net[0].reshape(-1, 3)
    tris = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6],
                     [4, 5, 8], [4, 8, 7]])
    return p, n, net, (verts, tris)


def test_control_points_of_net():
    _, _, net, _ = synthetic_scene()
    c = control_points_of(net)
    # A 3x3 net has 9 points of which 4 are contacts: 5 control points.
    assert c.shape == (5, 3)
    corners = net[0, ::2, ::2].reshape(-1, 3)
    assert not any(np.allclose(c_, k) for c_ in c for k in corners)


def test_meshcat_is_local_and_html_self_contained(tmp_path):
    meshcat = make_meshcat()
    assert "localhost" in meshcat.web_url()
    empty = len(meshcat.StaticHtml())
    p, n, net, mesh = synthetic_scene()
    add_survey_overlays(meshcat, p_W=p, n_W=n, control_points=control_points_of(net), mesh=mesh)
    frame_region(meshcat, (0.125, -0.025, 0.175, 0.025))
    path = write_replay(meshcat, tmp_path / "replay.html")
    html = path.read_text()
    assert "<html" in html.lower()
    # The overlays are embedded (the scene's commands are encoded inside the file).
    assert len(html) > empty + 2000
    # Self-contained: the viewer script is inlined, nothing is fetched from a network.
    assert "src=\"http" not in html and "src='http" not in html


def test_contacts_are_drawn_per_quality_class():
    from palpate.io.replay import QUALITY_RGBA

    meshcat = make_meshcat()
    p, n, net, mesh = synthetic_scene()
    quality = (["ok", "edge", "bridged", "tainted"] * len(p))[:len(p)]
    add_survey_overlays(meshcat, p_W=p, n_W=n, quality=quality)
    for k, cls in enumerate(quality):
        assert meshcat.HasPath(f"/survey/contacts/{cls}/{k}")
        assert not meshcat.HasPath(f"/survey/contacts/{k}")
    assert set(QUALITY_RGBA) == {"ok", "edge", "bridged", "tainted"}


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (tools/ensure_chromium.sh)")
def test_replay_renders_in_headless_chromium(tmp_path):
    from PIL import Image

    meshcat = make_meshcat()
    p, n, net, mesh = synthetic_scene()
    add_survey_overlays(meshcat, p_W=p, n_W=n, control_points=control_points_of(net), mesh=mesh)
    frame_region(meshcat, (0.125, -0.025, 0.175, 0.025), distance_m=0.12)
    html = write_replay(meshcat, tmp_path / "replay.html")
    shot = tmp_path / "shot.png"
    chromium(["--virtual-time-budget=8000", f"--screenshot={shot}", html.as_uri()], tmp_path)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (600, 800)
    # Not blank: many colours, and the orange surface patch is on screen (r > g > b, saturated).
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 100
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r - b > 80) & (r > g) & (g > b)
    assert orange.mean() > 0.02, f"only {orange.mean():.4f} of the pixels show the patches"


# A script appended to a copy of the replay: once the embedded commands have run (the glTF
# loader parses asynchronously: it polls until a mesh under `wait_for` exists, at most 10 s), it
# lists every three.js mesh of the Meshcat scene as "path vertex-count has-vertex-colours" in a
# <pre>, which `chromium --dump-dom` prints.
SCENE_PROBE = """
<script>
(function () {
  var tries = 0;
  function meshes() {
    var out = [];
    viewer.scene.traverse(function (o) {
      if (!o.isMesh) return;
      var names = [], p = o;
      while (p) { if (p.name) names.unshift(p.name); p = p.parent; }
      var a = o.geometry && o.geometry.attributes;
      out.push(names.join('/') + ' ' + (a && a.position ? a.position.count : -1) + ' '
               + (a && a.color ? 1 : 0));
    });
    return out;
  }
  function probe() {
    var out = meshes();
    tries += 1;
    if (!out.some(function (l) { return l.indexOf('WAIT_FOR') >= 0; }) && tries < 40) {
      setTimeout(probe, 250);
      return;
    }
    var pre = document.createElement('pre');
    pre.id = 'scene-probe';
    pre.textContent = out.join('\\n');
    document.body.appendChild(pre);
  }
  setTimeout(probe, 1000);
})();
</script>
"""


def chromium(args, tmp_path):
    """Headless Chromium with software WebGL; its time limit scales with the machine's load."""
    return subprocess.run(
        [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args],
        check=True, timeout=render_timeout_s(), capture_output=True, text=True)


def scene_meshes(html_path, tmp_path, wait_for: str) -> dict[str, tuple[int, bool]]:
    """{scene path: (vertex count, has vertex colours)} of every mesh the browser built."""
    import re

    html = html_path.read_text()
    probe = tmp_path / "probe.html"
    cut = html.rfind("</body>")
    probe.write_text(html[:cut] + SCENE_PROBE.replace("WAIT_FOR", wait_for) + html[cut:])
    dom = chromium(["--dump-dom", "--virtual-time-budget=20000", probe.as_uri()],
                   tmp_path).stdout
    m = re.search(r'<pre id="scene-probe">(.*?)</pre>', dom, re.S)
    assert m, "the scene probe did not run: the replay's viewer failed to load"
    out = {}
    for line in m.group(1).strip().splitlines():
        path, count, colours = line.rsplit(" ", 2)
        out[path] = (int(count), colours == "1")
    return out


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (tools/ensure_chromium.sh)")
def test_replay_shows_robotis_arm_meshes_and_error_colours(tmp_path):
    """The station's replay in headless Chromium: each arm link is drawn with ROBOTIS's mesh
    (as many vertices as its OBJ file has triangle corners), the estimate carries per-vertex
    colours, and the screenshot shows the dark servos and the coloured surface."""
    from PIL import Image
    from pydrake.systems.analysis import Simulator

    from palpate.diagrams.scenario import scenario_from_yaml
    from palpate.diagrams.station import make_station
    from palpate.models import arm as arm_mod
    from palpate.models.surfaces import read_obj
    from palpate.io.replay import add_colored_mesh

    meshcat = make_meshcat()
    s = scenario_from_yaml("{}")
    station = make_station(s, meshcat=meshcat)
    ctx = station.CreateDefaultContext()
    station.GetInputPort("arm_position_command").FixValue(ctx, s.servo.q0)
    Simulator(station, ctx).AdvanceTo(0.02)
    p, n, net, (verts, tris) = synthetic_scene()
    add_survey_overlays(meshcat, p_W=p, n_W=n)
    rgb = np.column_stack([np.linspace(0, 1, len(verts)), np.zeros(len(verts)),
                           np.linspace(1, 0, len(verts))])
    add_colored_mesh(meshcat, "/survey/patches", verts, tris, rgb)
    frame_region(meshcat, s.survey.region, 0.05, distance_m=0.45)
    html = write_replay(meshcat, tmp_path / "replay.html")

    meshes = scene_meshes(html, tmp_path, wait_for="survey/patches")
    files = {**{k: v[0] for k, v in arm_mod.LINK_MESHES.items()},
             **{f"gripper_{k}_finger": v for k, v in arm_mod.FINGER_MESHES.items()}}
    for body, obj in files.items():
        _, triangles = read_obj(arm_mod.MODELS_DIR / arm_mod.MESH_DIR / obj)
        path = f"Scene/drake/visualizer/arm/{body}/arm/{body}_visual"
        assert path in meshes, f"{body}'s visual mesh is not in the scene"
        assert meshes[path][0] == 3 * len(triangles), body
    surface = [k for k in meshes if k.startswith("Scene/survey/patches")]
    assert surface and all(meshes[k][1] for k in surface), "no vertex colours on the estimate"

    shot = tmp_path / "shot.png"
    chromium(["--virtual-time-budget=8000", f"--screenshot={shot}", html.as_uri()], tmp_path)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    dark = (img.max(axis=2) < 45)                 # the XM430 servos (material "servo")
    assert dark.mean() > 0.002, f"only {dark.mean():.4f} of the pixels show the servos"


@pytest.mark.parametrize("region", [(0.125, -0.025, 0.175, 0.025), (0.14, -0.03, 0.16, 0.03),
                                    (0.11, -0.08, 0.21, 0.08), (0.05, 0.10, 0.15, 0.20)])
def test_default_camera_frames_the_region_and_the_arm(region):
    """Projected through Meshcat's default camera (pinhole, CAMERA_FOV_DEG vertical, 4:3): the
    region's centre is the middle of the picture, its corners and the pad's approach above it
    are in view, and the region spans at least a third of the frame's height or width (issue
    36: it was about a tenth of the frame, in a corner), never less than from the camera
    before."""
    from palpate.io.replay import CAMERA_DIRECTION, CAMERA_FOV_DEG, region_view

    z = 0.035
    x0, y0, x1, y1 = region
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, z])
    f = 1.0 / np.tan(np.radians(CAMERA_FOV_DEG) / 2)       # image half-height = 1

    def view(target, d, direction):
        back = np.asarray(direction, float) / np.linalg.norm(direction)
        eye = target + d * back
        right = np.cross(-back, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -back)

        def project(p):
            v = np.asarray(p, float) - eye
            depth = -(v @ back)
            assert depth > 0
            return np.array([f * (v @ right) / depth, f * (v @ up) / depth])

        corners = np.array([project([x, y, z]) for x in (x0, x1) for y in (y0, y1)])
        span = max(np.ptp(corners[:, 0]) / (8 / 3), np.ptp(corners[:, 1]) / 2)
        return corners, span, project

    target, d = region_view(region, z)
    corners, span, project = view(target, d, CAMERA_DIRECTION)
    assert np.all(np.abs(corners[:, 0]) <= 4 / 3) and np.all(np.abs(corners[:, 1]) <= 1)
    assert np.allclose(project(c), 0.0, atol=1e-9)               # the middle of the picture
    above = project(c + [0, 0, 0.04])
    assert abs(above[0]) <= 4 / 3 and abs(above[1]) <= 1
    assert span >= 0.33, span      # 0.35-0.47 here; the camera of issue 29 gave about 0.1
    # The old fixed camera (0.4 m from the region's centre): the region was smaller there.
    _, old_span, _ = view(c, 0.4, (0.6, -0.6, 0.53))
    assert span >= 1.5 * old_span, (span, old_span)


def test_render_time_limit_scales_with_the_load_per_core(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (8.0, 8.0, 8.0))
    assert render_timeout_s() == 4 * RENDER_TIMEOUT_S             # load 8 on 2 cores
    monkeypatch.setattr(os, "getloadavg", lambda: (0.5, 0.5, 0.5))
    assert render_timeout_s() == RENDER_TIMEOUT_S                  # never below the quiet limit
    monkeypatch.setattr(os, "getloadavg", lambda: (400.0, 0, 0))
    assert render_timeout_s() == 1200.0
