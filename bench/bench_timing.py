"""The survey's time law (systems/joint_timing.py) against Drake's TOPP-RA on its own moves.

Every move the probe controller times in a small survey (3x3, the default scenario otherwise;
``--quick``: 2x2) is recorded as the controller passes it to ``time_optimal``: the IK samples
``q`` (N, 4) [rad] at arc lengths ``s`` (N,) [m] of the face centre F (frame W), the bounds
(four joints and the arc length itself: the Cartesian transit cap) and the corners where the
path stops. Each is then timed twice:

- ours: ``time_optimal`` (forward/backward pass on the phase plane over the samples);
- Drake: ``pydrake.multibody.optimization.Toppra`` over a C2 cubic spline of the same samples
  (``PiecewisePolynomial.CubicWithContinuousSecondDerivatives``, the five coordinates as the
  path's rows), the same bounds as ``AddJointVelocityLimit`` / ``AddJointAccelerationLimit``,
  on the samples as its grid points; a path that stops at corners is solved piece by piece
  between them (each from rest to rest, as ours), the durations summed.

Reported per move and in total: the durations, the largest joint speed and acceleration each
law asks of the path (evaluated on a fine resampling of the same spline, as a share of the
bound), and the compute time per move; Drake is run twice, on the samples as its grid and on
its own ``CalcGridPoints`` (default ``CalcGridPointsOptions``). Run: ``python -m bench --only
timing`` or ``python bench/bench_timing.py [--quick] [--moves]`` (``--moves``: one row per move).

Measured (2026-12-25, the 3x3 default survey: 30 moves of 26-51 samples, 9 straight with
corner stops and 21 smooth hops; joint_timing.py as of main 4e56801; 2-core machine at load
~16, CPU times):

============================  ==========  ====================  ===========================
                              ours        Toppra, sample grid   Toppra, CalcGridPoints
============================  ==========  ====================  ===========================
moves solved                  30          30                    26 (4 smooth hops: None)
total duration (solved)       24.13 s     25.07 s (+3.9 %)      21.83 s vs ours 21.17 (+3.1 %)
per move, straight + stops    --          +0.7 % med, +1.5 max  +0.4 % median, +1.2 % max
per move, smooth hops         --          +5.5 % med, +7.6 max  +4.7 % median, +6.6 % max
CPU per move (median / max)   2.3/3.0 ms  7.8/10.0 ms           29/80 ms
peak joint speed / bound      1.001       1.002                 1.000
peak joint accel / bound      1.22        2.16                  1.15
============================  ==========  ====================  ===========================

The accelerations are read on a C2 cubic spline of the samples: ours bounds the samples'
finite differences (so up to 22 % over on the spline of a smooth hop, on straight moves
1.005), Toppra its spline at the grid points only (kInterpolation), over in between on the
coarse grid. Adoption needed the same durations within 1 % at no more compute: Toppra gives it
on the straight moves only, is 3.4-12x slower to compute and fails on 4 moves with its own
grid, so systems/joint_timing.py stays (docs/survey.md).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def survey_moves(lines: int, points: int) -> list[dict]:
    """The moves a lines x points default survey times: dicts of q, s, v, a, stops."""
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey
    from palpate.systems import joint_timing, probe_planning

    moves = []
    real = joint_timing.time_optimal

    def recording(q, s, v_max, a_max, **kw):
        moves.append({"q": np.array(q, float), "s": np.array(s, float),
                      "v": np.array(v_max, float), "a": np.array(a_max, float),
                      "stops": tuple(int(i) for i in kw.get("stops", ()))})
        return real(q, s, v_max, a_max, **kw)

    scenario = Scenario()
    scenario.survey.lines, scenario.survey.points = lines, points
    probe_planning.time_optimal = recording
    try:
        run_survey(scenario)
    finally:
        probe_planning.time_optimal = real
    return moves


def _pieces(n: int, stops) -> list[tuple[int, int]]:
    cuts = sorted({0, n - 1, *[int(i) for i in stops if 0 < int(i) < n - 1]})
    return list(zip(cuts[:-1], cuts[1:]))


def coordinate_plant(n: int):
    """A finalized plant of ``n`` free prismatic coordinates: Toppra wants as many positions as
    the path has rows, and its velocity and acceleration limits read only the path (the plant
    serves torque and frame limits, not used here)."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import PrismaticJoint, SpatialInertia

    plant = MultibodyPlant(0.0)
    parent = plant.world_frame()
    for i in range(n):
        body = plant.AddRigidBody(f"c{i}", SpatialInertia.SolidSphereWithMass(0.1, 0.01))
        plant.AddJoint(PrismaticJoint(f"c{i}", parent, body.body_frame(), [1.0, 0.0, 0.0]))
        parent = body.body_frame()
    plant.Finalize()
    return plant


_PLANTS: dict = {}


def toppra_duration(move: dict, drake_grid: bool = False) -> tuple[float, list]:
    """(duration [s], [(path, s(t)) per piece]) of Drake's TOPP-RA on ``move``: on the samples
    as grid points, or (``drake_grid``) on Drake's own CalcGridPoints of the spline."""
    from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
    from pydrake.trajectories import PiecewisePolynomial

    q, s, v, a = move["q"], move["s"], move["v"], move["a"]
    plant = _PLANTS.get(q.shape[1])
    total, laws = 0.0, []
    for i0, i1 in _pieces(len(s), move["stops"]):
        ss = s[i0:i1 + 1]
        if len(ss) < 3:
            # Two samples: a straight piece in joint space, a cubic through its ends.
            ss = np.linspace(ss[0], ss[-1], 3)
            qq = np.array([np.interp(ss, s[i0:i1 + 1], q[i0:i1 + 1, j])
                           for j in range(q.shape[1])])
        else:
            qq = q[i0:i1 + 1].T
        path = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(ss, qq, True)
        grid = (Toppra.CalcGridPoints(path, CalcGridPointsOptions()) if drake_grid
                else ss.reshape(-1, 1))
        toppra = Toppra(path, plant, grid)
        toppra.AddJointVelocityLimit(-v, v)
        toppra.AddJointAccelerationLimit(-a, a)
        law = toppra.SolvePathParameterization()
        if law is None:
            return float("nan"), laws
        total += law.end_time() - law.start_time()
        laws.append((path, law))
    return total, laws


def _peaks_toppra(laws, v, a) -> tuple[float, float]:
    """Largest |qdot_j| / v_j and |qddot_j| / a_j over the pieces (1000 samples each)."""
    vel = acc = 0.0
    for path, law in laws:
        t = np.linspace(law.start_time(), law.end_time(), 1000)
        for tau in t:
            s_, sd, sdd = law.value(tau)[0, 0], law.EvalDerivative(tau, 1)[0, 0], \
                law.EvalDerivative(tau, 2)[0, 0]
            d1 = path.EvalDerivative(s_, 1).ravel()
            d2 = path.EvalDerivative(s_, 2).ravel()
            vel = max(vel, float(np.max(np.abs(d1 * sd) / v)))
            acc = max(acc, float(np.max(np.abs(d1 * sdd + d2 * sd * sd) / a)))
    return vel, acc


def _peaks_ours(move, law) -> tuple[float, float]:
    """The same peaks for our law: finite differences of q(t) on a 1 ms resampling of the
    samples' cubic spline through the law's s(t)."""
    from scipy.interpolate import CubicSpline

    q, s, v, a = move["q"], move["s"], move["v"], move["a"]
    vel = acc = 0.0
    for i0, i1 in _pieces(len(s), move["stops"]):
        ss = s[i0:i1 + 1]
        spline = CubicSpline(ss, q[i0:i1 + 1], bc_type="natural") if len(ss) >= 3 else None
        t = np.arange(0.0, law.duration, 1e-3)
        st = np.array([law.s_at(x) for x in t])
        keep = (st >= ss[0]) & (st <= ss[-1])
        if keep.sum() < 5:
            continue
        qt = (spline(st[keep]) if spline is not None else
              np.array([np.interp(st[keep], ss, q[i0:i1 + 1, j])
                        for j in range(q.shape[1])]).T)
        qd = np.diff(qt, axis=0) / 1e-3
        qdd = np.diff(qd, axis=0) / 1e-3
        vel = max(vel, float(np.max(np.abs(qd) / v)))
        acc = max(acc, float(np.max(np.abs(qdd[1:-1]) / a)) if len(qdd) > 2 else 0.0)
    return vel, acc


def compare(moves: list[dict]) -> list[dict]:
    from palpate.systems.joint_timing import time_optimal

    out = []
    for n in {m["q"].shape[1] for m in moves}:     # built once, outside the timings
        _PLANTS[n] = coordinate_plant(n)
    for m in moves:
        c0 = time.process_time()
        ours = time_optimal(m["q"], m["s"], m["v"], m["a"], stops=m["stops"])
        c1 = time.process_time()
        t_drake, laws = toppra_duration(m)
        c2 = time.process_time()
        t_grid, laws_grid = toppra_duration(m, drake_grid=True)
        c3 = time.process_time()
        ov, oa = _peaks_ours(m, ours)
        dv, da = _peaks_toppra(laws, m["v"], m["a"]) if laws else (float("nan"),) * 2
        gv, ga = (_peaks_toppra(laws_grid, m["v"], m["a"]) if laws_grid
                  else (float("nan"),) * 2)
        out.append({"samples": len(m["s"]), "stops": len(m["stops"]),
                    "length_m": float(m["s"][-1]),
                    "ours_s": ours.duration, "toppra_s": t_drake,
                    "ours_cpu_ms": 1e3 * (c1 - c0), "toppra_cpu_ms": 1e3 * (c2 - c1),
                    "ours_peak_v": ov, "ours_peak_a": oa,
                    "toppra_peak_v": dv, "toppra_peak_a": da,
                    "toppra_grid_s": t_grid, "toppra_grid_cpu_ms": 1e3 * (c3 - c2),
                    "toppra_grid_peak_v": gv, "toppra_grid_peak_a": ga})
    return out


def run(quick: bool) -> list[dict]:
    grid = (2, 2) if quick else (3, 3)
    per_move = compare(survey_moves(*grid))
    ok = [r for r in per_move if np.isfinite(r["toppra_s"])]
    ours = sum(r["ours_s"] for r in ok)
    drake = sum(r["toppra_s"] for r in ok)
    rel = [abs(r["toppra_s"] - r["ours_s"]) / r["ours_s"] for r in ok if r["ours_s"] > 0]
    tag = f"{grid[0]}x{grid[1]} default survey, {len(per_move)} moves"
    return [
        {"name": f"time law: total move time, ours ({tag})", "value": ours, "unit": "s"},
        {"name": f"time law: total move time, Drake Toppra ({tag}; {len(per_move) - len(ok)} "
                 "unsolved)", "value": drake, "unit": "s"},
        {"name": f"time law: largest |Toppra - ours| / ours per move ({tag})",
         "value": max(rel) if rel else float("nan"), "unit": "1"},
        {"name": f"time law: median |Toppra - ours| / ours per move ({tag})",
         "value": float(np.median(rel)) if rel else float("nan"), "unit": "1"},
        {"name": f"time law: total move time on Drake's CalcGridPoints, Toppra / ours ({tag}; "
                 f"{sum(not np.isfinite(r['toppra_grid_s']) for r in per_move)} unsolved)",
         "value": (sum(r["toppra_grid_s"] for r in per_move if np.isfinite(r["toppra_grid_s"]))
                   / max(sum(r["ours_s"] for r in per_move
                             if np.isfinite(r["toppra_grid_s"])), 1e-12)), "unit": "1"},
        {"name": f"time law: compute per move, Toppra on CalcGridPoints (median; {tag})",
         "value": float(np.median([r["toppra_grid_cpu_ms"] for r in per_move])),
         "unit": "ms CPU"},
        {"name": f"time law: compute per move, ours (median; {tag})",
         "value": float(np.median([r["ours_cpu_ms"] for r in per_move])), "unit": "ms CPU"},
        {"name": f"time law: compute per move, Toppra (median; {tag})",
         "value": float(np.median([r["toppra_cpu_ms"] for r in per_move])), "unit": "ms CPU"},
        {"name": f"time law: peak joint speed / bound, ours / Toppra (max; {tag})",
         "value": [max(r["ours_peak_v"] for r in per_move),
                   max(r["toppra_peak_v"] for r in ok) if ok else float("nan")], "unit": "1"},
        {"name": f"time law: peak joint accel / bound, ours / Toppra (max; {tag})",
         "value": [max(r["ours_peak_a"] for r in per_move),
                   max(r["toppra_peak_a"] for r in ok) if ok else float("nan")], "unit": "1"},
    ]


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    if "--moves" in sys.argv:
        for r in compare(survey_moves(*((2, 2) if quick else (3, 3)))):
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
    else:
        for r in run(quick=quick):
            print(r)
