"""The sensor-calibration diagram: a station (simulated or the real arm) driven through the poses
of a :class:`~palpate.systems.pose_sequence.PoseSequence`, its sensor outputs logged.

Wiring (contract port names only, so ``hardware=True`` runs unchanged)::

    station.arm_position_measured --> pose_sequencer --arm_position_command--> station

Loggers at ``log_period_s``: the station's ``imu_accel_S``, ``imu_gyro_S``, ``imu_mag_S``,
``pressure_kPa`` and the sequencer's ``segment``. :func:`run_calibration_poses` runs it through
the one runner (:mod:`palpate.diagrams.runner`; the sequencer ends the run) and returns one
recording per segment, as ``record(seconds)`` of :func:`palpate.app.calibration.calibrate_sensors`
returns them (times [s] of the simulation clock, readings as the station outputs them).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from palpate.diagrams.contract import (ARM_POSITION_COMMAND, ARM_POSITION_MEASURED, IMU_ACCEL,
                                       IMU_GYRO, IMU_MAG, PRESSURE, SENSOR_PORTS)
from palpate.diagrams.hardware_station import close_hardware_station
from palpate.diagrams.runner import Pacer, make_simulator, run_until_done
from palpate.diagrams.station import make_station
from palpate.systems.pose_sequence import PoseSequence, PoseSequencer

#: Recording keys of each sensor port.
_KEYS = {IMU_ACCEL: "accel", IMU_GYRO: "gyro", IMU_MAG: "mag", PRESSURE: "pressure"}


def run_calibration_poses(scenario, sequence: PoseSequence, *, q0, hardware: bool = False,
                          pacer: Pacer | None = None, log_period_s: float = 0.01) -> list[dict]:
    """Drive ``make_station(scenario, hardware)`` through ``sequence`` from the joint
    positions ``q0`` [rad]; one recording dict per segment (``t``, ``accel``, ``gyro``,
    ``mag``, ``pressure``). On hardware, pass the wall-clock ``pacer``; the station is closed
    (the arm holding its last pose) when the run ends, the arm stopped first if it fails."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(scenario, hardware=hardware))
    try:
        sequencer = builder.AddNamedSystem("pose_sequencer", PoseSequencer(sequence, q0=q0))
        builder.Connect(station.GetOutputPort(ARM_POSITION_MEASURED),
                        sequencer.GetInputPort(ARM_POSITION_MEASURED))
        builder.Connect(sequencer.GetOutputPort(ARM_POSITION_COMMAND),
                        station.GetInputPort(ARM_POSITION_COMMAND))
        loggers = {name: LogVectorOutput(station.GetOutputPort(name), builder, log_period_s)
                   for name in SENSOR_PORTS}
        loggers["segment"] = LogVectorOutput(sequencer.GetOutputPort("segment"), builder,
                                             log_period_s)
        simulator = make_simulator(builder.Build())
        # The longest the sequence can take: every ramp, the timeouts, holds and windows.
        budget = sum(sequence.record_s) + len(sequence.poses) * (
            sequence.timeout_s + sequence.settle_s + 2 * np.pi / min(sequence.max_speed, 1e9)
            + 1.0)
        done = run_until_done(simulator, end_time_s=budget, step_s=sequence.period_s,
                              pacer=pacer)
    except BaseException:
        if hardware:
            station.GetSubsystemByName("dynamixel_arm").arm.stop()
        raise
    finally:
        if hardware:
            close_hardware_station(station)
    if not done:
        raise RuntimeError("the calibration poses did not finish within their time budget")
    context = simulator.get_context()
    logs = {name: logger.FindLog(context) for name, logger in loggers.items()}
    segment = np.asarray(logs["segment"].data())[0]
    records = []
    for k in range(len(sequence.poses)):
        keep = segment == k
        rec = {"t": np.asarray(logs["segment"].sample_times())[keep].copy()}
        for name, key in _KEYS.items():
            data = np.asarray(logs[name].data()).T[keep]
            rec[key] = data[:, 0].copy() if key == "pressure" else data.copy()
        records.append(rec)
    return records


__all__ = ["run_calibration_poses"]
