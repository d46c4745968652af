"""Station speed: real-time factor free, pressing, sliding and over a whole probe cycle.

The arm is driven open loop by a precomputed joint trajectory (a Drake TrajectorySource, no
Python in the loop besides the station's own systems), pad face down, through the phases of a
survey probe (issue 5): a 1 s move at the safe height, a descent at 10 mm/s that ends 1.5 mm
below the surface (about 2 N on the compliant pad), a 0.5 s dwell, a 1 s retract; plus a
slide of 10 mm along the surface while pressed. Each phase is timed separately in process CPU
time (single-threaded: equal to wall time on a quiet machine, far less noisy on a shared one);
the cost per plant step is that time over the steps.

    python -m bench --only station [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from palpate.diagrams.runner import make_simulator
from palpate.diagrams.scenario import Scenario, scenario_from_yaml
from palpate.diagrams.station import make_station, station_surface
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import solve_probe_ik

SAFE_CLEARANCE = 0.02  # pad face above the surface while moving [m]
PRESS_DEPTH = 0.001  # commanded face position below the surface at the end of the descent [m]
DESCENT_SPEED = 0.01  # [m/s]


def _face_path(surf, spots):
    """Waypoints (t, p_WF) of probes at ``spots``; returns (times, points, phases)."""
    times, points, phases = [], [], []
    t = 0.0

    def add(dt, p, phase):
        nonlocal t
        t += dt
        times.append(t)
        points.append(np.asarray(p, dtype=float))
        phases.append(phase)

    x, y = spots[0]
    z = float(surf.height(x, y))
    add(0.0, (x, y, z + SAFE_CLEARANCE), "start")
    add(0.5, (x, y, z + SAFE_CLEARANCE), "settle")
    for i, (x, y) in enumerate(spots):
        z = float(surf.height(x, y))
        if i > 0:
            add(1.0, (x, y, z + SAFE_CLEARANCE), "move")
        depth = SAFE_CLEARANCE + PRESS_DEPTH
        for k in range(1, 11):  # the descent, in 10 segments (IK is nonlinear)
            add(depth / DESCENT_SPEED / 10, (x, y, z + SAFE_CLEARANCE - depth * k / 10), "descend")
        add(0.5, (x, y, z - PRESS_DEPTH), "dwell")
        add(1.0, (x, y, z + SAFE_CLEARANCE), "retract")
    return np.array(times), points, phases


def _station_with_trajectory(scenario, times, q_knots):
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario))
    traj = PiecewisePolynomial.FirstOrderHold(times, np.array(q_knots).T)
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), station.GetInputPort("arm_position_command"))
    return builder.Build(), station


def _time_phases(scenario, times, points, phases):
    q_knots = [solve_probe_ik(p, p_ET=P_EF) for p in points]
    diagram, station = _station_with_trajectory(scenario, times, q_knots)
    sim = make_simulator(diagram)
    ctx = sim.get_mutable_context()
    station_ctx = station.GetMyContextFromRoot(ctx)
    sim.Initialize()
    walls: dict[str, float] = {}
    sims: dict[str, float] = {}
    max_force = 0.0
    force_port = station.GetOutputPort("sim_pad_compression_N")
    for i in range(1, len(times)):
        t0 = time.process_time()
        # Advance in 50 ms chunks to sample the force (cheap: one output evaluation each).
        t = ctx.get_time()
        while t < times[i] - 1e-12:
            t = min(times[i], t + 0.05)
            sim.AdvanceTo(t)
            max_force = max(max_force, float(force_port.Eval(station_ctx)[0]))
        walls[phases[i]] = walls.get(phases[i], 0.0) + time.process_time() - t0
        sims[phases[i]] = sims.get(phases[i], 0.0) + times[i] - times[i - 1]
    return walls, sims, max_force


def _slide(scenario, surf, x, y, length):
    """Press at (x, y), then slide the pad +length along x at 10 mm/s while pressed."""
    pts, ts = [], []
    z = float(surf.height(x, y))
    for t, p in [(0.0, (x, y, z + SAFE_CLEARANCE)), (0.5, (x, y, z + SAFE_CLEARANCE)),
                 (2.7, (x, y, z - PRESS_DEPTH)), (3.2, (x, y, z - PRESS_DEPTH))]:
        ts.append(t)
        pts.append(np.array(p))
    n = 10
    for k in range(1, n + 1):
        xs = x + length * k / n
        ts.append(3.2 + (length / DESCENT_SPEED) * k / n)
        pts.append(np.array([xs, y, float(surf.height(xs, y)) - PRESS_DEPTH]))
    phases = ["start", "settle", "descend", "dwell"] + ["slide"] * n
    return _time_phases(scenario, np.array(ts), pts, phases)


def run(quick: bool) -> list[dict]:
    rows = []
    configs = [("dt 2 ms", Scenario())]
    if not quick:
        configs.append(("dt 4 ms", scenario_from_yaml("plant: {time_step: 0.004}")))
    for label, scenario in configs:
        dt = scenario.plant.time_step
        surf = station_surface(scenario)
        cx, cy = 0.15, 0.0
        spots = ([(cx - 0.015, cy), (cx + 0.015, cy + 0.015)] if quick else
                 [(cx - 0.02, cy - 0.02), (cx, cy), (cx + 0.02, cy + 0.02),
                  (cx - 0.02, cy + 0.02)])
        times, points, phases = _face_path(surf, spots)
        walls, sims, fmax = _time_phases(scenario, times, points, phases)
        total_wall = sum(walls.values())
        total_sim = sum(sims.values())
        rtf = total_sim / total_wall
        tag = f" ({label})"
        rows.append(dict(name="station probe cycle real-time factor" + tag, value=rtf,
                         unit="x", target=">= 5", passed=bool(rtf >= 5.0),
                         note=f"{len(spots)} probes, {total_sim:.1f} s simulated in "
                              f"{total_wall:.1f} CPU s; convex_peak; max force {fmax:.2f} N"))
        for phase in ("move", "descend", "dwell", "retract"):
            if phase not in sims:
                continue
            rows.append(dict(name=f"station {phase} real-time factor" + tag,
                             value=sims[phase] / walls[phase], unit="x",
                             note=f"{sims[phase]:.1f} s simulated"))
        rows.append(dict(name="station step cost out of contact" + tag,
                         value=1e6 * walls["move"] / (sims["move"] / dt) if "move" in walls
                         else 1e6 * walls["retract"] / (sims["retract"] / dt),
                         unit="us/step", note="move phase at the safe height"))
        rows.append(dict(name="station step cost in contact" + tag,
                         value=1e6 * walls["dwell"] / (sims["dwell"] / dt), unit="us/step",
                         note="dwell phase, pad pressed ~2 N"))
        slide_w, slide_s, _ = _slide(scenario, surf, cx - 0.015, cy, 0.01 if quick else 0.02)
        rows.append(dict(name="station sliding real-time factor" + tag,
                         value=slide_s["slide"] / slide_w["slide"], unit="x",
                         note=f"pad pressed and slid {10 if quick else 20} mm at 10 mm/s"))
    return rows


if __name__ == "__main__":
    for row in run(quick=True):
        print(row)
