"""The survey's probe controller: a state machine over lines of probe targets (thesis ch. 3-5).

Sequence (thesis 3.3.4 and chapter 5):

1. ``ALIGN_MOVE``/``CALIBRATE``: go to the alignment pose (the face centre F above the region's
   start, end effector pointing straight down) and hold still for ``calibrate_s`` so that the
   fusion filter can estimate its gyroscope bias; at the end take the frame alignment
   ``R_WN = R_WS_fk * R_NS^T`` (thesis eqs 3.38-3.39, ``imu_world_aligned``).  The thesis aligns
   with x_E along x_W; we align in the survey's own pointing-down pose, where the pad hangs
   untilted (its tilt springs carry no gravity torque) so the alignment holds exactly the
   orientation the probes use.
2. For each target (line, index, x, y): check reachability of every point of the probe
   (``ProbeKinematics.solve`` raises :class:`~palpate.errors.UnreachableError`) *before moving*;
   an unreachable target is recorded as a miss and skipped.  ``MOVE``: straight-line moves of F
   at ``move_speed_m_s``, first up to ``safe_z_m`` then across, with the constant approach
   orientation (``x_E = -z_W``; yaw follows the target, the only freedom a 4-DOF arm leaves).
   The last waypoint is just above where the contacts already recorded nearby say the
   surface can be (:meth:`ProbeController.expected_band`); without neighbours, the safe height.
   ``ARRIVE``: wait until the measured F is within ``arrive_tol_m`` of the waypoint.
3. ``DESCEND`` at ``descent_speed_m_s`` until the contact detector reports contact; ``PRESS``
   on at ``press_speed_m_s`` until the barometer excess reaches ``press_kPa`` (the soft pad
   needs a little force to lie flat on a slope), then hold.
   No contact down to the floor ``max(table_z + table_clearance, expected_z - max_below)``
   (expected_z: the scenario's, or the lowest the neighbours allow):
   record a miss and go on (never drive into the table).
4. ``DWELL`` at least ``dwell_min_s`` and until the pad is settled (gyroscope norm below
   ``settle_gyro_rad_s`` and the fused normal steady within ``settle_deg`` over
   ``settle_window_s``) or ``dwell_max_s``; then record the contact (the normal averaged over
   the settle window): position from forward
   kinematics carried to the face through the module geometry and the fused tilt,
   ``p_WF = p_WE + R_WE p_EP + R_WS p_PF_S`` with ``R_WS = R_WN R_NS``, and normal
   ``n_W = R_WS[:, 2]``.
5. ``RETRACT`` straight up to ``safe_z_m``; next target; ``DONE`` after the last.

Safety, checked on every tick: pressure over the baseline above ``max_excess_kPa`` (the force
limit) aborts the probe (miss, retract) or, outside a probe, stops; no new IMU frame for
``stale_s`` (by its sequence number and stamp where the stream gives them, else by its values)
or a non-finite reading stops; new frames with unchanged values for ``frozen_s`` are named as a
diagnosis (``watchdog.frozen``), not a stop; a commanded joint step beyond
``max_joint_step_rad`` stops.
``STOPPED`` holds the measured joint positions and never moves again.

Structure: the phases are the :class:`Phase` enum and each has one handler
(``ProbeController._on_<phase>``, dispatched by ``_HANDLERS``) after the checks every tick runs
(:meth:`ProbeController._watch`, :meth:`ProbeController._force_limit`).  The state
(:class:`ProbeState`, abstract state in the Drake Context) is split by concern: the current
``motion``, the ``probe`` in progress, the ``watchdog``'s memory and the ``record`` of what the
survey produced.

Frames: W base, E end effector, S sensor, F face centre, P pad pivot, N filter earth frame
(docs/ARCHITECTURE.md).  Metres, radians, seconds, kPa.  The pure core is
:class:`ProbeController` (``step(state, inputs) -> state``, no Drake); the Drake wrapper is
:class:`ProbeControllerSystem`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from palpate.errors import UnreachableError
from palpate.systems.arm_ik import align_world_from_filter
from palpate.systems.contact import Contact
from palpate.systems.probe_planning import ProbeKinematics, ProbePlanner  # noqa: F401
from palpate.systems.probe_state import (  # noqa: F401 (the public names, re-exported)
    ModuleGeometry, ControllerConfig, ProbeInputs, Miss, Phase, PHASES, Motion, ProbeProgress,
    Watchdog, Record, ProbeState, approach_R_WE, quat_to_R, rotation_between, R_WS_from_tilt,
    _floats, angle_deg, ProbeRecord, rate_of)


class ProbeController(ProbePlanner):
    """Pure survey state machine: ``state = controller.step(state, inputs)`` (constructor: see
    :class:`~palpate.systems.probe_planning.ProbePlanner`)."""

    # ---- the state machine -------------------------------------------------------------------
    def initial_state(self) -> ProbeState:
        return ProbeState()

    def done(self, s: ProbeState) -> bool:
        return s.phase in (Phase.DONE, Phase.STOPPED)

    def step(self, state: ProbeState, u: ProbeInputs) -> ProbeState:
        """One control tick at time ``u.t``; returns the new state (``state`` is not modified).

        The watchdogs and the force limit run first, in every phase; then the handler of the
        phase (``_HANDLERS``)."""
        if state.phase in (Phase.DONE, Phase.STOPPED):
            return state
        s = state.copy()
        q_meas = np.asarray(u.q, float)
        stopped = self._watch(s, u, q_meas)
        if stopped is not None:
            return stopped
        R_WE, p_WE = np.asarray(u.R_WE, float), np.asarray(u.p_WE, float)
        tick = _Tick(u, q_meas, R_WE, p_WE, self.p_WF_nominal(R_WE, p_WE), float(u.excess_kPa))
        stopped = self._force_limit(s, tick)
        if stopped is not None:
            return stopped
        # Every tick (a servo model in the monitor must see every command); the monitor
        # itself only reports in the moving phases.
        watched = self._watch_motion(s, tick)
        if watched is not None:
            return watched
        return self._HANDLERS[s.phase](self, s, tick)

    # ---- checks of every tick ----------------------------------------------------------------
    def _watch(self, s: ProbeState, u: ProbeInputs, q_meas) -> ProbeState | None:
        """Non-finite and stale sensor readings: the stopped state, or None."""
        c, t, w = self.cfg, u.t, s.watchdog
        # Scalar checks (this runs at every control tick): the IMU sample as a tuple of floats.
        imu = tuple(_floats(u.gyro_S)) + tuple(_floats(u.accel_S))
        if not all(map(math.isfinite, imu)) or not all(map(math.isfinite, _floats(q_meas))):
            return self._stop(s, t, np.where(np.isfinite(q_meas), q_meas, 0.0)
                              if s.q_cmd is None else s.q_cmd,
                              f"non-finite sensor reading at t={t:.3f} s")
        changed = w.last_imu is None or imu != w.last_imu
        if changed:
            w.last_imu, w.last_imu_change_t = imu, t
        frame = u.imu_frame
        if frame is None:  # no frame numbers (the simulated station): a new value is new
            if not changed and t - w.last_imu_change_t > c.stale_s:
                return self._stop(s, t, q_meas, f"stale IMU: no new sample for "
                                  f"{t - w.last_imu_change_t:.3f} s (> stale_s {c.stale_s} s)")
            return None
        if w.last_frame is None or frame != w.last_frame:
            w.last_frame, w.last_frame_t = frame, t
        elif t - w.last_frame_t > c.stale_s:
            return self._stop(s, t, q_meas, f"stale IMU: no new frame for "
                              f"{t - w.last_frame_t:.3f} s (> stale_s {c.stale_s} s; the last, "
                              f"sequence number {int(frame[0])}, stamped {frame[1]:.3f} s)")
        if not changed and not w.frozen and t - w.last_imu_change_t > c.frozen_s:
            w.frozen = (f"frozen IMU readings: new frames (now sequence number {int(frame[0])}) "
                        f"but the same gyro and accelerometer values since t="
                        f"{w.last_imu_change_t:.3f} s (> frozen_s {c.frozen_s:g} s): the sensor "
                        "may be stuck behind a live microcontroller; check its wiring")
        return None

    def _force_limit(self, s: ProbeState, k: "_Tick") -> ProbeState | None:
        """Track the largest excess; over the limit abort the probe (and retract) or, outside
        a probe, stop.  Returns the stopped state or None."""
        c, t = self.cfg, k.u.t
        s.max_excess_kPa = max(s.max_excess_kPa, k.excess)
        s.probe.max_excess_kPa = max(s.probe.max_excess_kPa, k.excess)
        if k.excess > c.max_excess_kPa:
            self._taint(s, "force_limit")
            if s.phase in (Phase.DESCEND, Phase.PRESS, Phase.DWELL):
                self._miss(s, t, f"force limit: pressure {k.excess:.2f} kPa over baseline "
                                 f"> max_excess_kPa {c.max_excess_kPa}", kind="force_limit")
                self._retract(s, t, k.p_F)
            elif s.phase != Phase.RETRACT:
                return self._stop(s, t, k.q_meas, f"unexpected contact: pressure "
                                  f"{k.excess:.2f} kPa over baseline in phase {s.phase}")
        return None

    @staticmethod
    def _taint(s: ProbeState, kind: str) -> None:
        """Note a safety event ``kind`` of the current probe: a contact it records is then
        ``tainted`` (issue 23 item 4, issue 25)."""
        if kind not in s.probe.safety:
            s.probe.safety = s.probe.safety + (kind,)

    def _watch_motion(self, s: ProbeState, k: "_Tick") -> ProbeState | None:
        """The motion monitor (signals the real arm has too): a blocked descent is a miss
        (retract, next probe), a joint tracking error in transit stops the survey; None when
        nothing happened.  Runs every tick (its servo model follows every command); the
        probe's largest residual is kept, and a residual over the tracking limit while the
        pad is pressed (the monitor's own check needs a quiet barometer) is noted as a safety
        event of the probe (``ProbeProgress.safety_events``, carried into its record)."""
        if s.q_cmd is None:
            return None
        t = k.u.t
        z_cmd = float(k.p_F[2])
        if s.phase == Phase.DESCEND:        # only the stall check needs the commanded height
            R_WE_c, p_WE_c = self.kin.forward(s.q_cmd)
            z_cmd = float(self.p_WF_nominal(np.asarray(R_WE_c), np.asarray(p_WE_c))[2])
        s.watchdog.monitor, event = self.monitor.check(
            s.watchdog.monitor, t=t, phase=str(s.phase), q_cmd=_floats(s.q_cmd),
            q_meas=_floats(k.q_meas), z_cmd=z_cmd, z_meas=float(k.p_F[2]),
            excess_kPa=k.excess)
        i = s.probe.target
        tg = self.target(s, i) if 0 <= i < self.planned(s) else None
        if self.monitor.servo is not None:
            res = s.watchdog.monitor.residual
            s.probe.max_residual_rad = max(s.probe.max_residual_rad, res)
            if (res > self.monitor.cfg.track_rad and s.phase in (Phase.PRESS, Phase.DWELL)
                    and not any(e.startswith("pushed") for e in s.probe.safety_events)):
                s.probe.safety_events = s.probe.safety_events + (
                    f"pushed: the arm is {res:.3f} rad off the servo model while pressing at "
                    f"t = {t:.2f} s (something besides the pad is in contact)",)
                self._taint(s, "pushed")
        if event is None:
            mon = s.watchdog.monitor
            if any(math.isfinite(getattr(mon, f, math.nan)) for f in ("stall_since",
                                                                       "track_since")):
                self._taint(s, "monitor")   # a condition began: this probe's contact is tainted
            return None
        leaving = s.phase == Phase.RETRACT and any(
            e.startswith("blocked") for e in s.probe.safety_events)
        if leaving:
            # Lifting off what blocked the descent: the arm was pressed against it (its servos
            # pushed), so it springs back behind the model; not a new collision.
            return None
        self._taint(s, event.kind)
        where = f"probe (line {tg.line}, index {tg.index}): " if tg is not None else ""
        s.probe.safety_events = s.probe.safety_events + (f"{event.kind}: {event.describe()}",)
        if event.kind == "blocked" and s.phase == Phase.DESCEND:
            self._miss(s, t, event.describe(), kind="blocked")
            self._retract(s, t, k.p_F)
            s.q_cmd = np.array(k.q_meas, float)    # stop pushing: hold where the arm is
            s.watchdog.monitor = self.monitor.initial_state()   # the model restarts here
            return s
        return self._stop(s, t, k.q_meas, f"{where}{event.describe()} in phase {s.phase}")

    # ---- one handler per phase ---------------------------------------------------------------
    def _on_start(self, s: ProbeState, k: "_Tick") -> ProbeState:
        c, t = self.cfg, k.u.t
        above = np.array([self.align_xy[0], self.align_xy[1], c.safe_z_m])
        try:
            q_goal = np.asarray(self.kin.solve(above, k.q_meas), float)
        except UnreachableError as e:
            return self._stop(s, t, k.q_meas, f"alignment pose unreachable: {e}")
        # Joint-space move from wherever the arm starts (it may not point down yet).
        s.phase, s.phase_t0 = Phase.ALIGN_MOVE, t
        s.motion = Motion(seg_from=above, then=Phase.CALIBRATE, q_from=k.q_meas.copy(),
                          q_goal=q_goal, align_duration=float(np.max(np.abs(q_goal - k.q_meas)))
                          / c.joint_speed_rad_s)
        return self._on_align_move(s, k)

    def _on_align_move(self, s: ProbeState, k: "_Tick") -> ProbeState:
        m, t = s.motion, k.u.t
        frac = 1.0 if m.align_duration <= 0 else min(1.0, (t - s.phase_t0) / m.align_duration)
        s.q_cmd = m.q_from + frac * (m.q_goal - m.q_from)
        if frac >= 1.0:
            s.phase, s.phase_t0 = Phase.ARRIVE, t
        return s

    def _on_calibrate(self, s: ProbeState, k: "_Tick") -> ProbeState:
        t = k.u.t
        if t - s.phase_t0 >= self.cfg.calibrate_s:
            # Thesis eq. 3.39 (imu_world_aligned): R_WN = R_WS_fk R_NS^T.
            s.R_WN = align_world_from_filter(self.R_WS_fk(k.R_WE), np.asarray(k.u.R_NS, float))
            return self._start_next_target(s, t, k.p_F, k.q_meas)
        return s

    def _touched_on_approach(self, s: ProbeState, k: "_Tick") -> ProbeState | None:
        """Contact while moving to (or waiting above) a probe: on the final way down the surface
        is higher than predicted, so press from here; elsewhere, stop."""
        m, t = s.motion, k.u.t
        if m.then != Phase.DESCEND or not k.u.in_contact:
            return None
        if s.phase == Phase.ARRIVE:
            here = m.seg_from
        else:
            here, seg, finished = self._advance_segment(s, t)
            pts = m.path.points
            last = len(pts) - 2
            d = pts[-1] - pts[-2] if len(pts) > 1 else np.zeros(3)
            final_down = finished or (seg == last and d[2] < -1e-9
                                      and math.hypot(d[0], d[1]) < 1e-3)
            if not final_down and s.probe.blended and s.phase == Phase.MOVE:
                return self._reapproach(s, t, here)
            if not final_down:
                return self._stop(s, t, k.q_meas, f"unexpected contact in transit at "
                                  f"{np.round(k.p_F, 4)} m (above the safe height's surface?)")
        s.phase, s.probe.t_contact, m.path = Phase.PRESS, t, None
        m.seg_from, m.seg_t0 = np.asarray(here, float), t
        m.line_top = m.seg_from
        return s

    def _follow_line(self, s: ProbeState, k: "_Tick") -> tuple[ProbeState | None, int, bool]:
        """Command the current point of the path; (stopped state or None, segment, finished)."""
        m = s.motion
        p, seg, finished = self._advance_segment(s, k.u.t)
        pts = m.path.points
        line = (pts[seg], pts[seg + 1]) if len(pts) > 1 else None
        reason = self._command(s, p, k.q_meas, line, q=m.path.q_at(k.u.t))
        if reason:
            return self._stop(s, k.u.t, k.q_meas, reason), seg, True
        return None, seg, finished

    def _on_move(self, s: ProbeState, k: "_Tick") -> ProbeState:
        touched = self._touched_on_approach(s, k)
        if touched is not None:
            return touched
        stopped, _, finished = self._follow_line(s, k)
        if stopped is not None:
            return stopped
        if finished:
            s.phase, s.phase_t0 = Phase.ARRIVE, k.u.t
        return s


    def _on_retract(self, s: ProbeState, k: "_Tick") -> ProbeState:
        """Up from the surface: straight to the safe height and on to the next target (after a
        miss or an abort), or the lift of a blended path, which becomes ``MOVE`` once the pad
        is off the surface (contact is expected until then)."""
        stopped, seg, finished = self._follow_line(s, k)
        if stopped is not None:
            return stopped
        t, m = k.u.t, s.motion
        if m.then is None:
            if finished:
                s.phase_t0 = t
                return self._start_next_target(s, t, m.seg_from, k.q_meas)
            return s
        if finished:
            s.phase, s.phase_t0 = Phase.ARRIVE, t
        elif seg >= 1 and not k.u.in_contact:
            s.phase, s.phase_t0 = Phase.MOVE, t
        return s

    def _on_arrive(self, s: ProbeState, k: "_Tick") -> ProbeState:
        touched = self._touched_on_approach(s, k)
        if touched is not None:
            return touched
        c, t, m = self.cfg, k.u.t, s.motion
        err = float(np.linalg.norm(k.p_F - m.seg_from))
        # Before a descent the arm must also have caught up (F moving no faster than the
        # contact speed since the last tick): the servos' lag would carry it in faster.
        last = m.last_p_F
        m.last_p_F = (t, k.p_F)
        still = m.then != Phase.DESCEND or (
            last is not None and t > last[0]
            and float(np.linalg.norm(k.p_F - last[1])) <= c.descent_speed_m_s * (t - last[0]))
        if err <= c.arrive_tol_m and still:
            s.phase, s.phase_t0 = m.then, t
            if s.phase == Phase.DESCEND:
                m.seg_t0, m.line_top = t, m.seg_from
        elif t - s.phase_t0 > c.arrive_timeout_s:
            return self._stop(s, t, k.q_meas, f"arm did not reach {np.round(m.seg_from, 4)} m "
                              f"within {c.arrive_timeout_s} s (off by {err * 1000:.1f} mm)")
        return s

    def _on_descend(self, s: ProbeState, k: "_Tick") -> ProbeState:
        if k.u.in_contact:
            s.phase, s.probe.t_contact = Phase.PRESS, k.u.t
            return self._on_press(s, k)
        return self._lower(s, k, self.cfg.descent_speed_m_s)

    def press_speed(self, excess_kPa: float) -> float:
        """Press speed [m/s] at a barometer excess: ``press_speed_max_m_s`` far from
        ``press_kPa``, falling linearly over the last ``press_slow_kPa`` to ``press_speed_m_s``
        (the pad is met fast and reaches the press force slowly: small overshoot)."""
        c = self.cfg
        left = (c.press_kPa - float(excess_kPa)) / c.press_slow_kPa
        return c.press_speed_m_s + (c.press_speed_max_m_s - c.press_speed_m_s) * min(
            1.0, max(0.0, left))

    def _on_press(self, s: ProbeState, k: "_Tick") -> ProbeState:
        c = self.cfg
        if k.excess >= c.press_kPa:
            # Pressed enough for the soft pad to settle onto the surface: hold here.
            return self._begin_dwell(s, k.u.t)
        return self._lower(s, k, self.press_speed(k.excess))

    def _lower(self, s: ProbeState, k: "_Tick", speed: float) -> ProbeState:
        """Move F straight down from ``motion.seg_from`` at ``speed`` since ``seg_t0`` towards
        the descent floor: at the floor a press dwells, a descent records a miss and retracts."""
        t, m, floor = k.u.t, s.motion, s.probe.descent_floor_z
        z = m.seg_from[2] - speed * (t - m.seg_t0)
        here = np.array([m.seg_from[0], m.seg_from[1], z])
        m.seg_from, m.seg_t0 = here, t
        if z <= floor:
            if s.phase == Phase.PRESS:
                return self._begin_dwell(s, t)
            if k.p_F[2] - floor > self.monitor.cfg.stall_m:
                self._miss(s, t, f"the pad stopped at z = {k.p_F[2]:.4f} m (commanded "
                                 f"{floor:.4f} m) with no pressure: blocked", kind="blocked")
            else:
                self._miss(s, t, f"no contact down to z = {floor:.4f} m", kind="no_contact")
            self._retract(s, t, here)
            return s
        top = m.line_top if m.line_top is not None else here
        reason = self._command(s, here, k.q_meas, (top, np.array([top[0], top[1], floor])))
        if reason:
            return self._stop(s, t, k.q_meas, reason)
        return s

    def _begin_dwell(self, s: ProbeState, t) -> ProbeState:
        s.phase, s.phase_t0 = Phase.DWELL, t
        s.probe.normal_history = s.probe.pressure_history = ()
        return s

    def _on_dwell(self, s: ProbeState, k: "_Tick") -> ProbeState:
        """Hold until settled: over the last ``settle_window_s`` the fused normal within
        ``settle_deg``, the barometer's rate under ``settle_kPa_s`` and the gyroscope under
        ``settle_gyro_rad_s`` (after at least ``dwell_min_s``), or ``dwell_max_s`` at most;
        then record the contact with its settle time and lift towards the next target."""
        c, t, u, p = self.cfg, k.u.t, k.u, s.probe
        if c.normal_mode == "aligned":
            R_WS = s.R_WN @ np.asarray(u.R_NS, float)
        else:   # the filter's up direction in S: z_N expressed in S
            R_WS = R_WS_from_tilt(self.R_WS_fk(k.R_WE), np.asarray(u.R_NS, float)[2, :])
        n_W = R_WS[:, 2]
        w = c.settle_window_s
        p.normal_history = tuple((tt, n) for tt, n in p.normal_history
                                 if t - tt <= w) + ((t, n_W),)
        p.pressure_history = tuple((tt, e) for tt, e in p.pressure_history
                                   if t - tt <= w) + ((t, k.excess),)
        dt_in = t - s.phase_t0
        full = len(p.normal_history) > 1 and t - p.normal_history[0][0] >= 0.9 * w
        steady = full and max(angle_deg(n, n_W) for _, n in p.normal_history) <= c.settle_deg
        still = float(np.linalg.norm(u.gyro_S)) < c.settle_gyro_rad_s
        calm = full and abs(rate_of(p.pressure_history)) <= c.settle_kPa_s
        if not u.in_contact and dt_in > 0.05:
            self._miss(s, t, "contact lost during dwell", kind="contact_lost")
            self._retract(s, t, k.p_F)
            return s
        if not (dt_in >= c.dwell_max_s or (dt_in >= c.dwell_min_s and steady and still
                                            and calm)):
            return s
        tg = self.target(s, p.target)
        # The normal: the mean over the settle window (averages the filter's noise).
        n = np.mean([v for _, v in p.normal_history], axis=0)
        n = n / np.linalg.norm(n)
        R_WS = rotation_between(n_W, n) @ R_WS
        point = self.face_contact_point(self.contact_point(k.R_WE, k.p_WE, R_WS, k.excess),
                                        R_WS, tg.pitch)
        # After a safety event of this probe (monitor condition, force limit) the contact is
        # never recorded as good (issue 23 item 4); the survey outputs classify the rest.
        quality = "tainted" if p.safety else "ok"
        s.contacts = s.contacts + (Contact(tg.line, tg.index, point, n, t, settle_s=dt_in,
                                           quality=quality),)
        s.probe_log = s.probe_log + (ProbeRecord(
            tg.line, tg.index, p.t_contact, t, p.max_excess_kPa, dt_in,
            dt_in < c.dwell_max_s, p.approach, p.predicted_z, p.predicted_std,
            p.max_residual_rad, p.safety_events),)
        if c.blend:
            return self._start_next_target(s, t, k.p_F, k.q_meas, from_contact=True)
        self._retract(s, t, k.p_F)
        return s

    def _on_end(self, s: ProbeState, k: "_Tick") -> ProbeState:
        return s

    _HANDLERS = {
        Phase.START: _on_start, Phase.ALIGN_MOVE: _on_align_move,
        Phase.CALIBRATE: _on_calibrate, Phase.MOVE: _on_move, Phase.ARRIVE: _on_arrive,
        Phase.DESCEND: _on_descend, Phase.PRESS: _on_press, Phase.DWELL: _on_dwell,
        Phase.RETRACT: _on_retract, Phase.DONE: _on_end, Phase.STOPPED: _on_end,
    }


@dataclasses.dataclass(frozen=True)
class _Tick:
    """One tick's inputs with what every handler derives from them (frame W)."""

    u: ProbeInputs
    q_meas: np.ndarray      # measured joints (4,) [rad]
    R_WE: np.ndarray
    p_WE: np.ndarray
    p_F: np.ndarray         # untilted face centre from forward kinematics [m]
    excess: float           # barometer excess [kPa]


class ProbeControllerSystem(LeafSystem):
    """Drake wrapper of :class:`ProbeController`, ticking every ``period_s``.

    Input ports:
        arm_position_measured (4,) [rad]; X_WE (abstract RigidTransform, from ArmKinematics);
        q_NS (4,) fused orientation of S in N, quaternion w-x-y-z (the MadgwickFilter output);
        imu_gyro_S (3,) [rad/s]; imu_accel_S (3,) [m/s^2]; imu_frame (2,), optional: the
        newest IMU frame's sequence number and stamp [s] (freshness judged by it when connected);
        in_contact (1,) and pressure_excess_kPa (1,) from the ContactDetector.
    The tick after the survey is done or stopped, the update returns
    ``EventStatus.ReachedTermination``: the simulator stops (diagrams/runner.py).

    Output ports:
        arm_position_command (4,) [rad] (the measured positions until the first tick);
        contacts (abstract tuple of Contact, all recorded so far);
        status (abstract ProbeState: phase, misses, stop reason, alignment R_WN);
        phase (1,): index of the phase in PHASES (for the streams).
    """

    def __init__(self, controller: ProbeController, period_s: float = 0.01):
        super().__init__()
        self.controller = controller
        self._q = self.DeclareVectorInputPort("arm_position_measured", 4)
        self._X_WE = self.DeclareAbstractInputPort("X_WE", AbstractValue.Make(RigidTransform()))
        self._q_NS = self.DeclareVectorInputPort("q_NS", 4)
        self._gyro = self.DeclareVectorInputPort("imu_gyro_S", 3)
        self._accel = self.DeclareVectorInputPort("imu_accel_S", 3)
        # Optional: (sequence number, stamp [s]) of the newest IMU frame (the real stream).
        self._frame = self.DeclareVectorInputPort("imu_frame", 2)
        self._contact = self.DeclareVectorInputPort("in_contact", 1)
        self._excess = self.DeclareVectorInputPort("pressure_excess_kPa", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(controller.initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "arm_position_command", 4, self._calc_command,
            prerequisites_of_calc={self.abstract_state_ticket(self._state),
                                   self.input_port_ticket(self._q.get_index())})
        self.DeclareAbstractOutputPort(
            "contacts", lambda: AbstractValue.Make(()), self._calc_contacts,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(ProbeState()), self._calc_status,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "phase", 1, lambda ctx, out: out.SetAtIndex(
                0, float(Phase(self.probe_state(ctx).phase).code)),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def probe_state(self, context) -> ProbeState:
        return context.get_abstract_state(self._state).get_value()

    def _R_NS_value(self, context) -> np.ndarray:
        return quat_to_R(self._q_NS.Eval(context))

    def _inputs(self, context) -> ProbeInputs:
        X_WE = self._X_WE.Eval(context)
        return ProbeInputs(
            t=context.get_time(), q=self._q.Eval(context),
            R_WE=X_WE.rotation().matrix(), p_WE=X_WE.translation(),
            R_NS=self._R_NS_value(context), gyro_S=self._gyro.Eval(context),
            accel_S=self._accel.Eval(context),
            in_contact=bool(self._contact.Eval(context)[0] > 0.5),
            excess_kPa=float(self._excess.Eval(context)[0]),
            imu_frame=(tuple(float(v) for v in self._frame.Eval(context))
                       if self._frame.HasValue(context) else None))

    def _update(self, context, state):
        s = self.probe_state(context)
        if self.controller.done(s):
            # The tick after the survey ended: end the run (sim and hardware alike).
            return EventStatus.ReachedTermination(
                self, "survey done" if s.phase == Phase.DONE else f"stopped: {s.stop_reason}")
        new = self.controller.step(s, self._inputs(context))
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        return EventStatus.Succeeded()

    def _calc_command(self, context, output):
        s = self.probe_state(context)
        output.SetFromVector(s.q_cmd if s.q_cmd is not None else self._q.Eval(context))

    def _calc_contacts(self, context, output):
        output.set_value(tuple(self.probe_state(context).contacts))

    def _calc_status(self, context, output):
        output.set_value(self.probe_state(context))
