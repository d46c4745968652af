"""Freshness of a sensor sample by its frame, not by its values (issue 35, item 5).

A healthy stream whose readings happen to be constant (a quiet sensor at rest, a quantised
count) stopped every deploy after 0.26 s as ``stale IMU``: the probe controller judged freshness
by the values. Where the stream gives frame numbers (the hardware station's ``imu_frame``: the
sequence number and the microcontroller's stamp), a frame is new when they change; values that
stay the same over new frames for ``frozen_s`` are a separate diagnosis, named, not a stop.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.systems.probe_controller import ProbeController, ProbeInputs
from tests.test_probe_controller import CFG, DT, PLAN, CartesianArm, GEO, World, run


class FramedWorld(World):
    """The test world with numbered frames: the readings are frozen from ``frozen_after`` [s]
    (the frames keep coming), the frames themselves stop at ``frames_stop_after`` [s]."""

    def __init__(self, *, frozen_after=None, frames_stop_after=None, **kw):
        super().__init__(**kw)
        self.frozen_after, self.frames_stop_after = frozen_after, frames_stop_after
        self.seq, self.held = 0, None

    def sense(self, t, q_cmd):
        u, depth, p_F = super().sense(t, q_cmd)
        if self.frames_stop_after is None or t < self.frames_stop_after:
            self.seq += 1
        gyro, accel = u.gyro_S, u.accel_S
        if self.frozen_after is not None and t >= self.frozen_after:
            self.held = self.held or (gyro.copy(), accel.copy())
            gyro, accel = self.held
        u = dataclasses.replace(u, gyro_S=gyro, accel_S=accel,
                                imu_frame=(float(self.seq % 65536), self.seq * 0.005))
        return u, depth, p_F


@settings(max_examples=6, deadline=None)
@given(frozen_after=st.floats(0.0, 20.0))
def test_constant_readings_on_new_frames_never_stop_the_survey(frozen_after):
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, _ = run(ctrl, FramedWorld(frozen_after=frozen_after))
    assert s.phase == "DONE", s.stop_reason
    assert len(s.contacts) == len(PLAN)
    assert s.watchdog.frozen.startswith("frozen IMU readings"), s.watchdog.frozen
    assert f"> frozen_s {CFG.frozen_s:g} s" in s.watchdog.frozen


@settings(max_examples=6, deadline=None)
@given(stop_after=st.floats(1.0, 10.0))
def test_frames_that_stop_coming_stop_the_survey_within_stale_s(stop_after):
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, log = run(ctrl, FramedWorld(frames_stop_after=stop_after))
    assert s.phase == "STOPPED" and "stale IMU: no new frame" in s.stop_reason, s.stop_reason
    assert "sequence number" in s.stop_reason
    n_stop = list(log["phase"]).index("STOPPED")
    assert stop_after + CFG.stale_s - DT <= n_stop * DT <= stop_after + CFG.stale_s + 3 * DT


def test_without_frame_numbers_values_still_decide():
    """The simulated station gives no frame numbers: unchanged values are stale there."""
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, _ = run(ctrl, World(stale_after=3.0))
    assert s.phase == "STOPPED" and "stale IMU: no new sample" in s.stop_reason


def test_inputs_default_to_no_frame():
    u = ProbeInputs(t=0.0, q=np.zeros(4), R_WE=np.eye(3), p_WE=np.zeros(3), R_NS=np.eye(3),
                    gyro_S=np.zeros(3), accel_S=np.zeros(3), in_contact=False, excess_kPa=0.0)
    assert u.imu_frame is None


@pytest.mark.realtime
def test_the_stream_system_outputs_each_valid_frames_number_and_stamp():
    import time

    from pydrake.systems.analysis import Simulator

    from palpate.hardware import tactile_stream as ts
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    with EmulatedTactileModule(rate_hz=200.0, seed=5) as module:
        stream = ts.TactileStream(module.port)
        try:
            system = ts.TactileStreamSystem(stream, timeout_s=0.2)
            sim = Simulator(system)
            frames = []
            for k in range(1, 6):
                t0 = time.monotonic()
                sim.AdvanceTo(0.05 * k)
                time.sleep(max(0.0, 0.05 - (time.monotonic() - t0)))
                frames.append(tuple(system.GetOutputPort("imu_frame").Eval(sim.get_context())))
        finally:
            stream.close()
    seqs = [f[0] for f in frames]
    stamps = [f[1] for f in frames]
    assert len(set(seqs)) >= 3 and all(b >= a for a, b in zip(stamps, stamps[1:])), frames
