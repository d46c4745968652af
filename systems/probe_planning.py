"""Where the probe controller's probes go (issue 15): geometry of the module, reachability of
each probe before moving, the neighbours' height band, the estimate's prediction under the pad
face, and the timed, blended paths between probes (:class:`ProbePlanner`, the base of
:class:`~palpate.systems.probe_controller.ProbeController`).

Frames: W base, E end effector, F face centre (docs/ARCHITECTURE.md).  Metres, radians, seconds.
Pure numpy over :class:`ProbeKinematics`; no Drake.
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np

from palpate.errors import InputError, UnreachableError, input_error
from palpate.systems.contact_quality import DROP_MISS_KINDS
from palpate.systems.joint_timing import (corner_stops, hop_curve, hop_height, sample_polyline,
                                          time_optimal)
from palpate.systems.motion_monitor import MotionMonitor
from palpate.systems.probe_motion import PathMove, fit_predictor, footprint, predict_under_pad
from palpate.systems.probe_state import (ControllerConfig, Miss, ModuleGeometry, Phase,
                                         ProbeProgress, ProbeState)
from palpate.systems.survey_plan import ProbeTarget


class ProbeKinematics(Protocol):
    """What the controller needs of the arm (implemented over ``palpate.systems.kinematics``)."""

    def solve(self, p_WF: np.ndarray, q_near: np.ndarray) -> np.ndarray:
        """Joint positions (4,) putting the untilted face centre F at ``p_WF`` with the end effector
        pointing straight down; raises UnreachableError naming the target and the limit."""

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WE (3,3), p_WE (3,)) for joint positions q."""


class ProbePlanner:
    """Where the probes go: the controller's geometry, reachability, the surface prediction and
    the timed paths between probes (the base of :class:`~palpate.systems.probe_controller.
    ProbeController`, which holds the state machine).

    Args:
        plan: probe targets in visiting order (``palpate.systems.survey_plan.plan_lines``).
        kinematics: the arm (:class:`ProbeKinematics`).
        config: motion and safety limits.
        geometry: the module's pivot and face (``models/tactile_module.py``).
        align_xy: (x, y) of F at the alignment pose [m] (default: the first target).
        adaptive: an :class:`~palpate.systems.adaptive.AdaptivePlanner` or None. With one,
            ``plan`` is its seed plan and, once the plan is used up, each next target comes
            from ``adaptive.decide`` on the contacts so far; the targets it adds, the GP
            hyperparameters it warm-starts from and when it last searched them are kept in the
            state (``record.added``, ``record.adaptive_hyper``, ``record.adaptive_refit_at``),
            so the controller stays a pure function of its state.
        monitor: collision detection from joint tracking and stalled descents
            (:class:`~palpate.systems.motion_monitor.MotionMonitor`, default limits).
        follow_up: a :class:`~palpate.systems.follow_up.FollowUpPlanner` or None (issue 33).
            With one, once the plan (and the adaptive planner) is used up, the follow-ups of
            the contacts so far are planned once, each checked as every probe is (IK along
            its whole descent at its pitch), and appended to ``record.added`` (``origin``
            "follow-up ..."); ``record.follow_ups`` keeps what the planner said of each and
            ``record.follow_up_dropped`` the sentences of those no pitch reaches.
    """

    def __init__(self, plan: Sequence[ProbeTarget], kinematics: ProbeKinematics,
                 config: ControllerConfig = ControllerConfig(),
                 geometry: ModuleGeometry = ModuleGeometry(), align_xy=None, adaptive=None,
                 monitor: MotionMonitor | None = None, follow_up=None):
        if not plan:
            raise input_error("the survey plan is empty", where="probe controller",
                              fix="give at least one probe target")
        self.plan = tuple(plan)
        self.adaptive = adaptive
        self.follow_up = follow_up
        self.monitor = monitor if monitor is not None else MotionMonitor()
        self.kin = kinematics
        self.cfg = config
        self.geo = geometry
        self._p_EP = np.asarray(geometry.p_EP, dtype=float)
        self._p_PF_S = np.asarray(geometry.p_PF_S, dtype=float)
        self._R_ES = np.asarray(geometry.R_ES, dtype=float)
        self._p_EF = geometry.p_EF()
        self._line_key, self._knots = None, {}   # memo of _solve_on_line (a pure function)
        first = self.plan[0]
        self.align_xy = np.asarray(align_xy if align_xy is not None else (first.x, first.y), float)

    # ---- geometry --------------------------------------------------------------------------
    def _ik(self, p_WF, q_near, pitch: float = 0.0) -> np.ndarray:
        """IK of the face centre at ``p_WF`` (W) with the pad pitched by ``pitch`` [rad] from
        pointing straight down (the kinematics' ``solve``; its ``pitch`` keyword only when
        pitched, so a kinematics without one serves every untilted survey)."""
        if pitch == 0.0:
            return self.kin.solve(p_WF, q_near)
        return self.kin.solve(p_WF, q_near, pitch=pitch)

    def p_WF_nominal(self, R_WE, p_WE) -> np.ndarray:
        """Untilted face centre in W from an end-effector pose."""
        return p_WE + R_WE @ self._p_EF

    def R_WS_fk(self, R_WE) -> np.ndarray:
        """Untilted sensor orientation from the end-effector orientation."""
        return R_WE @ self._R_ES

    def contact_point(self, R_WE, p_WE, R_WS, excess_kPa: float = 0.0) -> np.ndarray:
        """Face centre with the pad tilted to R_WS and compressed by ``excess_kPa`` times
        ``compression_m_per_kPa`` along -x_E: p_WE + R_WE (p_EP - d x_E) + R_WS p_PF_S."""
        d = self.geo.compression_m_per_kPa * max(float(excess_kPa), 0.0)
        return p_WE + R_WE @ (self._p_EP - np.array([d, 0.0, 0.0])) + R_WS @ self._p_PF_S

    def floor_z(self) -> float:
        c = self.cfg
        floor = c.table_z_m + c.table_clearance_m
        if c.expected_z_m is not None:
            floor = max(floor, c.expected_z_m - c.max_below_m)
        return floor

    # ---- helpers -----------------------------------------------------------------------------
    def _begin_move(self, s: ProbeState, t, p_from, waypoints, then: Phase | None,
                    phase: Phase = Phase.MOVE, q_seed=None, alternatives=()):
        """Start a timed polyline of F (W) from ``p_from`` through ``waypoints``: with joint
        limits, the time-optimal law over the path sampled in joint space (:meth:`timed_path`,
        at rest at its corners), or the fastest of ``alternatives`` (smooth paths from
        ``p_from``, each a list of points it runs through without stopping: issue 23's smooth
        hop, :meth:`smooth_hops`) when one is faster; else one trapezoid at the transit
        limits.  ``MOVE`` goes on to ``ARRIVE`` and then ``then``; ``RETRACT`` with ``then``
        None goes on to the next target, with ``then`` DESCEND it is a blended lift that
        becomes ``MOVE``."""
        points = [np.asarray(p_from, float)] + [np.asarray(w, float) for w in waypoints]
        seed = q_seed if q_seed is not None else s.q_cmd
        # Every path ends at rest: ARRIVE then waits until the servos have caught up, so the
        # descent starts at the contact speed (a path ending at that speed, handed over to the
        # descent without the wait, let the lagging servos meet the surface at up to 42 mm/s).
        pitch = s.motion.pitch
        timed = self.timed_path(points, seed, pitch=pitch)
        if timed is not None:
            timed = (timed[0], timed[1], None)      # straight pieces: solved on their line
        for ways in alternatives:
            other = self.timed_path([points[0]] + list(ways), seed, smooth=True, pitch=pitch)
            if other is not None and (timed is None or other[0].duration < timed[0].duration):
                timed = other
        s.phase, s.phase_t0 = phase, t
        m = s.motion
        if timed is None:
            m.path = PathMove.make(points, t, self.cfg.move_speed_m_s, self.cfg.move_accel_m_s2)
        else:
            law, vertices, q_table = timed
            m.path = PathMove.timed(vertices, t, law, q_table)
        m.last_p_F = None
        m.seg_from, m.seg_t0, m.then = points[-1], t, then

    def time_law(self, points, q_seed):
        """The fastest timing of the polyline ``points`` of F (W), at rest at its corners
        (:meth:`timed_path`); None as there."""
        timed = self.timed_path(points, q_seed)
        return None if timed is None else timed[0]

    def timed_path(self, points, q_seed, smooth: bool = False, pitch: float = 0.0):
        """(time law, the path's vertices, (arc lengths, joints) of its samples) of the
        polyline ``points`` of F (W) with every joint within ``joint_speed_limit_rad_s`` /
        ``joint_accel_limit_rad_s2`` and F within the transit speed and acceleration
        (``systems/joint_timing.py`` over IK samples every ``ik_knot_m``, seeded from
        ``q_seed``), at rest at its corners, or, ``smooth``, at none (the points sample a
        smooth curve: every point is a sample and the joints' finite differences carry its
        curvature), from rest to rest.  None without joint limits,
        for a path of no length, or when a sample is unreachable, a joint jumps between
        samples (an IK branch switch) or the path cannot be timed (the move then stops with
        the reason when it gets there)."""
        c = self.cfg
        if not (math.isfinite(c.joint_speed_limit_rad_s)
                or math.isfinite(c.joint_accel_limit_rad_s2)):
            return None
        p, arc, corners = sample_polyline(points, c.ik_knot_m, 1 if smooth else 4)
        if len(arc) < 2 or arc[-1] <= 0.0:
            return None
        q = np.empty((len(arc), 5))
        seed = np.asarray(q_seed, float)
        try:
            for i, x in enumerate(p):
                seed = np.asarray(self._ik(x, seed, pitch), float)
                q[i, :4] = seed
        except UnreachableError:
            return None
        if np.any(np.abs(np.diff(q[:, :4], axis=0)) > c.max_joint_step_rad):
            return None
        q[:, 4] = arc
        v = [c.joint_speed_limit_rad_s] * 4 + [c.move_speed_m_s]
        a = [c.joint_accel_limit_rad_s2] * 4 + [c.move_accel_m_s2]
        try:
            law = time_optimal(q, arc, v, a, stops=() if smooth else corner_stops(p, corners))
        except InputError:
            return None
        return law, [p[i] for i in corners], (arc, q[:, :4])

    def smooth_hops(self, lift, end, approach, fs, uppers) -> list[list]:
        """Smooth hops (issue 23) from the top of the lift ``lift`` to ``end`` (above the
        approach point, or it) and straight down to ``approach`` (W): the points of each
        :func:`~palpate.systems.joint_timing.hop_curve` (leaving straight up, arriving
        straight down, so the path need not stop at either end), its control points raised
        ``hop_rise`` times the hop's length over its ends, then by 2 mm steps until the curve
        keeps ``travel_clearance_m`` over the surface's upper bound ``uppers`` (at the
        fractions ``fs`` of the way in (x, y)) and stays under ``safe_z_m``.  Empty when the
        hop has no length in (x, y) or no curve clears."""
        c = self.cfg
        lift, end = np.asarray(lift, float), np.asarray(end, float)
        reach = math.hypot(*(end[:2] - lift[:2]))
        if reach < 1e-3:
            return []
        need = np.asarray(uppers, float)[1:-1] + c.travel_clearance_m
        out = []
        for k in c.hop_rise:
            rise = max(k * reach, 0.002)
            while True:
                zc0, zc1 = lift[2] + rise, end[2] + rise
                z = hop_height(np.asarray(fs)[1:-1], lift[2], end[2], zc0, zc1)
                top = float(np.max(hop_height(np.linspace(0, 1, 21), lift[2], end[2], zc0,
                                              zc1)))
                if top > c.safe_z_m + 1e-9:
                    break
                if np.all(z >= need):
                    curve = hop_curve(lift, end, zc0, zc1, c.ik_knot_m)
                    ways = [lift] + list(curve[1:])
                    if approach[2] < end[2] - 1e-9:
                        ways.append(np.asarray(approach, float))
                    out.append(ways)
                    break
                rise += 0.002
        return out

    def _retract(self, s: ProbeState, t, p_from):
        """Straight up to the safe height, then the next target."""
        c = self.cfg
        p_from = np.asarray(p_from, float)
        self._begin_move(s, t, p_from, [np.array([p_from[0], p_from[1], c.safe_z_m])],
                         None, phase=Phase.RETRACT)

    def _solve_on_line(self, a: np.ndarray, b: np.ndarray, p: np.ndarray, seed,
                       pitch: float = 0.0) -> np.ndarray:
        """IK of the point p on the straight line a -> b: joint-space interpolation between IK
        solutions at knots every ``ik_knot_m`` along the line (memoised per line).  The chord
        error of that interpolation is second order in the knot spacing (microns at 2 mm),
        and it replaces one IK solve per tick by one per knot."""
        d = b - a
        length = math.sqrt(float(d.dot(d)))   # np.linalg.norm's arithmetic, without its call
        h = self.cfg.ik_knot_m
        if length <= 0.0 or h <= 0.0:
            return np.asarray(self._ik(p, seed, pitch), float)
        n = max(1, int(math.ceil(length / h)))
        u = min(max(float(np.dot(p - a, d)) / (length * length), 0.0), 1.0) * n
        k = min(int(u), n - 1)
        key = (a.tobytes(), b.tobytes(), pitch)
        if key != self._line_key:
            self._line_key, self._knots = key, {}
        q = []
        for j in (k, k + 1):
            if j not in self._knots:
                near = self._knots.get(j - 1, self._knots.get(j + 1, seed))
                self._knots[j] = np.asarray(self._ik(a + d * (j / n), near, pitch), float)
            q.append(self._knots[j])
        w = u - k
        return (1.0 - w) * q[0] + w * q[1]

    def _command(self, s: ProbeState, p_WF, q_meas, line=None, q=None) -> str | None:
        """Set q_cmd to put F at p_WF (on the straight ``line`` (a, b) when given; ``q``: the
        joints there, already known from the path's samples); returns a stop reason or
        None."""
        seed = s.q_cmd if s.q_cmd is not None else q_meas
        try:
            if q is not None:
                q = np.asarray(q, float)
            elif line is not None:
                q = self._solve_on_line(line[0], line[1], np.asarray(p_WF, float), seed,
                                        s.motion.pitch)
            else:
                q = np.asarray(self._ik(np.asarray(p_WF, float), seed, s.motion.pitch), float)
        except UnreachableError as e:
            return f"unreachable during motion: {e}"
        if s.q_cmd is not None and max(map(abs, (q - s.q_cmd).tolist())) > \
                self.cfg.max_joint_step_rad:
            j = int(np.argmax(np.abs(q - s.q_cmd)))
            i = s.probe.target
            tg = self.target(s, i) if 0 <= i < self.planned(s) else None
            where = f" on the way to probe (line {tg.line}, index {tg.index})" if tg else ""
            return (f"joint step {np.max(np.abs(q - s.q_cmd)):.3f} rad of joint{j + 1} exceeds "
                    f"max_joint_step_rad {self.cfg.max_joint_step_rad} at p_WF = "
                    f"{np.round(np.asarray(p_WF, float), 4)} m{where}: the arm would switch "
                    f"IK branch (a joint limit or the edge of the reach); move survey.region "
                    f"away from the edge of the reach or change survey.safe_height_m")
        s.q_cmd = q
        return None

    def _advance_segment(self, s: ProbeState, t) -> tuple[np.ndarray, int, bool]:
        """Point of the current path at time t, its segment, and whether it is finished."""
        return s.motion.path.at(t)

    def _stop(self, s: ProbeState, t, q_meas, reason: str) -> ProbeState:
        s.phase, s.phase_t0, s.stop_reason = Phase.STOPPED, t, reason
        s.q_cmd = np.array(q_meas, float)
        s.motion.path = None
        return s

    def target(self, s: ProbeState, i: int) -> ProbeTarget:
        """The i-th target of the survey: the plan's, then those added online (adaptive)."""
        n = len(self.plan)
        return self.plan[i] if i < n else s.record.added[i - n]

    def planned(self, s: ProbeState) -> int:
        """How many targets the survey has so far (the plan and those added online)."""
        return len(self.plan) + len(s.record.added)

    def _extend_plan(self, s: ProbeState, t) -> bool:
        """More targets once the plan is used up: the adaptive planner's next (until it stops),
        then, once, the follow-ups (:meth:`_plan_follow_ups`); True if a target was appended
        to ``s.record.added``."""
        if self.adaptive is not None and not s.record.adaptive_stop:
            if self._extend_adaptive(s, t):
                return True
        return self._plan_follow_ups(s, t)

    def _plan_follow_ups(self, s: ProbeState, t) -> bool:
        """Plan the follow-ups once (issue 33; pure: from the contacts, misses and probe log in
        ``s``), each passing :meth:`_check_reachable` at its pitch from where the arm is;
        True if any was appended to ``s.record.added``."""
        if self.follow_up is None or s.record.follow_up_planned:
            return False
        s.record.follow_up_planned = True
        s.record.follow_up_at = len(s.contacts)
        issued = self.plan + s.record.added
        where = {(tg.line, tg.index): (tg.x, tg.y) for tg in issued}
        drops = [where[(m.line, m.index)] for m in s.misses
                 if m.kind in DROP_MISS_KINDS and (m.line, m.index) in where]
        settled = [r.settled for r in s.probe_log] if len(s.probe_log) == len(s.contacts) \
            else None
        q_now = s.q_cmd

        def reachable(x, y, pitch):
            return self._check_reachable(ProbeTarget(-1, -1, x, y, pitch), q_now)

        plan = self.follow_up.plan(s.contacts, issued_xy=[(tg.x, tg.y) for tg in issued],
                                   settled=settled, drop_xy=drops, reachable=reachable)
        s.record.follow_up_dropped = tuple(why for _, why in plan.dropped)
        line = max(tg.line for tg in issued) + 1
        added = tuple(ProbeTarget(line, k, f.x, f.y, f.pitch, f"follow-up {k}: {f.reason}")
                      for k, f in enumerate(plan.targets))
        s.record.follow_ups = tuple(plan.targets)
        s.record.added = s.record.added + added
        return bool(added)

    def _extend_adaptive(self, s: ProbeState, t) -> bool:
        """Ask the adaptive planner for one more target (pure: the history is in ``s``);
        True if it gave one (appended to ``s.record.added``), False when it stops."""
        issued = [(tg.x, tg.y) for tg in self.plan] + [(tg.x, tg.y) for tg in s.record.added]
        d = self.adaptive.decide(s.contacts, issued, warm_start=s.record.adaptive_hyper,
                                 refit_at=s.record.adaptive_refit_at)
        if d.gp is not None:
            s.record.adaptive_hyper = d.gp.hyper
        if d.refit:
            s.record.adaptive_refit_at = len(s.contacts)
        s.record.adaptive_log = s.record.adaptive_log + ((t, d.reason, d.target,
                                                          d.predicted_rms_m),)
        if d.target is None:
            s.record.adaptive_stop = d.reason
            return False
        line = self.adaptive.config.seed_grid[0]
        n = sum(1 for tg in self.plan + s.record.added if tg.line == line)
        s.record.added = s.record.added + (ProbeTarget(line, n, *d.target),)
        return True

    def _miss(self, s: ProbeState, t, reason: str, kind: str = ""):
        tg = self.target(s, s.probe.target)
        s.misses = s.misses + (Miss(tg.line, tg.index, reason, t, kind),)

    def check_plan(self, q_start, spacing_m: float = 0.005) -> tuple[list[str], list[str]]:
        """The whole plan checked before the run (issue 23), along every nominal move, not only
        at the probe points: from ``q_start`` [rad] up to the safe height over the alignment
        point, then for each target across at the safe height, down to the descent floor and
        back up, IK every ``spacing_m`` seeded from the last solution.  Returns (refusals,
        notes): a refusal names a probe whose moves would switch IK branch (a joint jumping by
        more than ``max_joint_step_rad`` plus what the joint rate of 20 rad/m moves it between
        samples) and the fix; a note names a probe that is unreachable (it will be a miss)."""
        c = self.cfg
        floor = self.floor_z()
        refusals, notes = [], []
        q = np.asarray(q_start, float)
        here = np.array([self.align_xy[0], self.align_xy[1], c.safe_z_m])
        try:
            q = np.asarray(self.kin.solve(here, q), float)
        except UnreachableError as e:
            return [f"the alignment pose above {np.round(here, 4)} m is unreachable ({e}); "
                    f"move survey.region into the arm's reach"], notes
        limit = c.max_joint_step_rad + 20.0 * spacing_m
        for tg in self.plan:
            top = np.array([tg.x, tg.y, c.safe_z_m])
            bottom = np.array([tg.x, tg.y, floor])
            pts = []
            for a, b in ((here, top), (top, bottom), (bottom, top)):
                n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / spacing_m)))
                pts += [a + (b - a) * (k / n) for k in range(1, n + 1)]
            q_try = q
            try:
                for p in pts:
                    q_new = np.asarray(self.kin.solve(p, q_try), float)
                    step = float(np.max(np.abs(q_new - q_try)))
                    if step > limit:
                        j = int(np.argmax(np.abs(q_new - q_try)))
                        refusals.append(
                            f"probe (line {tg.line}, index {tg.index}) at ({tg.x:.4f}, "
                            f"{tg.y:.4f}) m: joint{j + 1} would jump {step:.3f} rad near "
                            f"p_WF = {np.round(p, 4)} m (an IK branch switch: a joint limit "
                            f"or the edge of the reach); move survey.region away from there "
                            f"or change survey.safe_height_m")
                        break
                    q_try = q_new
                else:
                    q, here = q_try, top
            except UnreachableError as e:
                notes.append(f"probe (line {tg.line}, index {tg.index}) is unreachable and "
                             f"will be a miss: {e}")
        return refusals, notes

    def _check_reachable(self, tg: ProbeTarget, q_near) -> str | None:
        """Solve IK for the transit point and along the whole descent; None if all reachable."""
        c = self.cfg
        zs = np.linspace(c.safe_z_m, self.floor_z(), max(2, c.reach_samples))
        q = np.asarray(q_near, float)
        try:
            for z in zs:
                q = self._ik(np.array([tg.x, tg.y, z]), q, tg.pitch)
        except UnreachableError as e:
            return f"unreachable: {e}"
        return None

    def expected_band(self, s: ProbeState, tg: ProbeTarget) -> tuple[float, float] | None:
        """Where the surface can be at ``tg`` given the contacts so far: each neighbour within
        ``neighbour_radius_m`` bounds it to its own height +- distance * tan(max_slope_deg).
        Returns (z_low, z_high) [m], the intersection of those bounds, or None without
        neighbours."""
        c = self.cfg
        slope = math.tan(math.radians(c.max_slope_deg))
        lows, highs = [], []
        for k in s.contacts:
            d = math.hypot(k.p_W[0] - tg.x, k.p_W[1] - tg.y)
            if d <= c.neighbour_radius_m:
                lows.append(k.p_W[2] - slope * d)
                highs.append(k.p_W[2] + slope * d)
        if not highs:
            return None
        # Every neighbour's cone must hold: the band is their intersection; if they disagree
        # (the slope bound was wrong somewhere) fall back to their union.
        low, high = max(lows), min(highs)
        if low > high:
            low, high = min(lows), max(highs)
        return low, high

    def predictor(self, s: ProbeState):
        """The estimate the approach predicts from (:func:`~palpate.systems.probe_motion.
        fit_predictor` over the contacts so far), or None: prediction off or too few
        contacts."""
        c = self.cfg
        if not c.predict or len(s.contacts) < max(2, c.predict_min_contacts):
            return None
        return fit_predictor(s.contacts)

    def prediction(self, gp, x: float, y: float) -> tuple[float, float] | None:
        """(z [m], std [m]): the highest surface the estimate predicts under the pad face
        centred at (x, y) (plus the config's test offset), or None: no estimate, or unsure
        (std over ``predict_max_std_m``)."""
        c = self.cfg
        if gp is None:
            return None
        z, sd, _ = predict_under_pad(gp, x, y, c.pad_half_width_m)
        if not (math.isfinite(z) and math.isfinite(sd)) or sd > c.predict_max_std_m:
            return None
        return z + c.prediction_offset_m, sd

    def _surface_upper(self, s: ProbeState, gp, x: float, y: float) -> float:
        """The highest the surface can be under the pad face centred at (x, y) [m, W] as far
        as the controller knows: the estimate's mean + k std when it is sure, else the
        neighbours' slope cones (at the face's corners), else the safe height."""
        c = self.cfg
        if gp is not None:
            # The estimate's prediction once (as :meth:`prediction` decides, sure or not).
            z, sd, upper = predict_under_pad(gp, x, y, c.pad_half_width_m)
            if math.isfinite(z) and math.isfinite(sd) and not sd > c.predict_max_std_m:
                return upper + c.prediction_offset_m
        highs = []
        for fx, fy in zip(*footprint(x, y, c.pad_half_width_m)):
            band = self.expected_band(s, ProbeTarget(-1, -1, float(fx), float(fy)))
            if band is None:
                return c.safe_z_m
            highs.append(band[1])
        return max(highs)

    def _start_next_target(self, s: ProbeState, t, p_F, q_meas,
                           from_contact: bool = False) -> ProbeState:
        """Plan the next reachable target: its descent floor, where the fast approach ends
        (the estimate's prediction plus a margin from its uncertainty; else the neighbours'
        band; else the safe height) and the path there (blended from the contact just recorded
        when ``from_contact``: lift, then straight to the approach point if that clears the
        surface's upper bound, else over a travel height about the object)."""
        c = self.cfg
        while True:
            s.probe = ProbeProgress(target=s.probe.target + 1)
            if s.probe.target >= self.planned(s) and not self._extend_plan(s, t):
                s.phase, s.phase_t0 = Phase.DONE, t
                return s
            tg = self.target(s, s.probe.target)
            reason = self._check_reachable(tg, s.q_cmd if s.q_cmd is not None else q_meas)
            if reason is None:
                break
            self._miss(s, t, reason, kind="unreachable")
        if tg.pitch != s.motion.pitch:
            return self._repitch(s, t, p_F, tg)
        gp = self.predictor(s)
        approach = self._plan_approach(s, tg, gp)
        start = np.asarray(p_F, float)
        # A pitched target is never blended from the last contact: over the safe height (its
        # tilted face and the mount behind it stay clear of the surface between probes).
        if from_contact and c.blend and tg.pitch == 0.0:
            lift = np.array([start[0], start[1], min(start[2] + c.lift_m, c.safe_z_m)])
            fs = np.linspace(0.0, 1.0, max(2, c.clearance_samples))
            uppers = [self._surface_upper(s, gp, *(lift[:2] + f * (approach[:2] - lift[:2])))
                      for f in fs]
            # The last approach_vertical_m straight down: a surface higher than predicted by up
            # to the margin is met at the end of that vertical, where the path comes to rest.
            above = np.array([tg.x, tg.y, min(approach[2] + c.approach_vertical_m, c.safe_z_m)])
            clear = all(lift[2] + f * (above[2] - lift[2]) >= u + c.travel_clearance_m
                        for f, u in zip(fs[1:-1], uppers[1:-1]))
            ways = [lift]
            if not clear:
                zt = min(c.safe_z_m, max(max(uppers) + c.travel_clearance_m, lift[2]))
                if zt > lift[2] + 1e-9:
                    ways.append(np.array([lift[0], lift[1], zt]))
                ways.append(np.array([tg.x, tg.y, max(zt, approach[2])]))
            if clear and above[2] > approach[2] + 1e-9:
                ways.append(above)
            if clear or approach[2] < ways[-1][2] - 1e-9:
                ways.append(approach)
            s.probe.blended = True
            end = above if above[2] > approach[2] + 1e-9 else approach
            hops = self.smooth_hops(lift, end, approach, fs, uppers) if c.smooth_hop else []
            self._begin_move(s, t, start, ways, Phase.DESCEND, phase=Phase.RETRACT,
                             alternatives=hops)
            return s
        self._path_over_safe_height(s, t, start, approach, Phase.MOVE)
        return s

    def _repitch(self, s: ProbeState, t, p_F, tg: ProbeTarget) -> ProbeState:
        """Change the pad's pitch for ``tg`` (issue 33's pitched follow-ups, and back): below
        the safe height, first straight up at the pitch held (this target is started again at
        the top); at the safe height, a joint-space move to the safe height over ``tg`` at its
        pitch (the wrist turns there, far above the surface), then the descent from there at
        the descent speed, the approach of a first probe (neighbours' band, no prediction:
        a pitched face meets the surface at its edge first)."""
        c = self.cfg
        start = np.asarray(p_F, float)
        if start[2] < c.safe_z_m - 1e-6:
            s.probe = ProbeProgress(target=s.probe.target - 1)
            self._retract(s, t, start)
            return s
        above = np.array([tg.x, tg.y, c.safe_z_m])
        q_from = np.asarray(s.q_cmd, float)
        try:
            q_goal = np.asarray(self._ik(above, q_from, tg.pitch), float)
        except UnreachableError as e:     # checked before (_check_reachable): not expected
            return self._stop(s, t, q_from, f"pitched approach unreachable: {e}")
        self._plan_approach(s, tg, None)
        s.probe.approach = "pitched" if tg.pitch else "safe height"
        s.phase, s.phase_t0 = Phase.ALIGN_MOVE, t
        m = s.motion
        m.path, m.last_p_F, m.pitch = None, None, tg.pitch
        m.seg_from, m.seg_t0, m.then = above, t, Phase.DESCEND
        m.q_from, m.q_goal = q_from, q_goal
        m.align_duration = float(np.max(np.abs(q_goal - q_from))) / c.joint_speed_rad_s
        return s

    def face_contact_point(self, point, R_WS, pitch: float) -> np.ndarray:
        """Where a face pressed at ``pitch`` touches (W): the face centre ``point`` moved to the
        lowest part of the square face under ``R_WS`` (the face spans x_S, y_S, half side
        ``pad_half_width_m``): along each face axis tilted more than 2 deg from horizontal,
        to the lower edge. An untilted probe, or a face that lay flat, keeps its centre."""
        point = np.asarray(point, float)
        if pitch == 0.0:
            return point
        R = np.asarray(R_WS, float)
        a, lim = self.cfg.pad_half_width_m, math.sin(math.radians(2.0))
        out = point.copy()
        for k in (0, 1):
            dz = float(R[2, k])
            if abs(dz) > lim:
                out = out - math.copysign(a, dz) * R[:, k]
        return out

    def _plan_approach(self, s: ProbeState, tg: ProbeTarget, gp) -> np.ndarray:
        """Set the probe's descent floor and approach mode; returns where the fast approach
        ends (p_WF [m]): the estimate ``gp``'s prediction + max(margin, k std) when it is sure,
        else just above the neighbours' band, else the safe height."""
        c = self.cfg
        floor = self.floor_z()
        slow_from, mode = c.safe_z_m, "safe height"
        band = self.expected_band(s, tg)
        if band is not None:
            floor = max(floor, band[0] - c.max_below_m)
            slow_from, mode = min(c.safe_z_m, band[1] + c.approach_clearance_m), "neighbours"
        pred = self.prediction(gp, tg.x, tg.y)
        if pred is not None:
            z, sd = pred
            s.probe.predicted_z, s.probe.predicted_std = z, sd
            z_fast = z + max(c.predict_margin_m, c.predict_k_std * sd)
            if z_fast < slow_from:
                slow_from, mode = z_fast, "predicted"
        slow_from = max(slow_from, floor + c.approach_clearance_m)
        s.probe.descent_floor_z, s.probe.approach = floor, mode
        return np.array([tg.x, tg.y, min(slow_from, c.safe_z_m)])

    def _reapproach(self, s: ProbeState, t, here) -> ProbeState:
        """A blended path touched something before its final descent: the surface is not where
        the estimate said.  Lift to the safe height and approach this target as the first
        probes do (neighbours' band, no prediction)."""
        tg = self.target(s, s.probe.target)
        s.probe.cautious, s.probe.blended = True, False
        s.probe.predicted_z = s.probe.predicted_std = float("nan")
        approach = self._plan_approach(s, tg, None)
        self._path_over_safe_height(s, t, np.asarray(here, float), approach, Phase.RETRACT)
        return s

    def _path_over_safe_height(self, s: ProbeState, t, start, approach, phase: Phase):
        """Up to the safe height, across, down to ``approach`` (the path of the first probes)."""
        c = self.cfg
        ways = []
        if start[2] < c.safe_z_m - 1e-9:
            ways.append(np.array([start[0], start[1], c.safe_z_m]))
        ways.append(np.array([approach[0], approach[1], c.safe_z_m]))
        if approach[2] < c.safe_z_m - 1e-9:
            ways.append(approach)
        self._begin_move(s, t, start, ways, Phase.DESCEND, phase=phase)
