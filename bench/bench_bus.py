"""Control-loop rate and jitter over the emulated Dynamixel bus (real dynamixel-sdk, pty).

Two figures:
- the bus cycle (GroupSyncWrite goal + GroupSyncRead present position of 4 servos) back to back:
  its rate and latency percentiles; the emulator answers at once (no 1 Mbit/s wire time, no
  Return Delay Time), so this is the host-side cost of dynamixel-sdk plus the pty;
- the DynamixelArmSystem's periodic update in a Drake Simulator at real-time rate 1.0 and the
  configured 10 ms period (HardwareConfig.control_period_s): the rate reached and the jitter of
  the update start times (wall clock) against the ideal period.

Timing on a shared 2-core machine is noisy: rerun on a quiet one for figures to quote.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from palpate.diagrams.runner import make_simulator
from palpate.hardware.config import HardwareConfig
from palpate.hardware.dynamixel_arm import DynamixelArm, DynamixelArmSystem
from palpate.hardware.dynamixel_emulator import EmulatedDynamixelBus


class _TimedArmSystem(DynamixelArmSystem):
    """Records the wall-clock start of every periodic update."""

    def __init__(self, arm, **kwargs):
        self.starts: list[float] = []
        super().__init__(arm, **kwargs)

    def _update(self, context, discrete_state):
        self.starts.append(time.perf_counter())
        super()._update(context, discrete_state)


def _row(name, value, unit, target=None, passed=None, note=""):
    row = {"name": name, "value": float(value), "unit": unit, "note": note}
    if target is not None:
        row["target"] = target
        row["passed"] = bool(passed)
    return row


def run(quick: bool) -> list[dict]:
    cycles = 300 if quick else 3000
    sim_seconds = 1.0 if quick else 10.0
    config = HardwareConfig()
    rows = []
    with EmulatedDynamixelBus([11, 12, 13, 14], seed=0) as bus:
        arm = DynamixelArm(config, port=bus.port, latency_timer_ms=16)
        arm.open()
        try:
            q = np.zeros(4)
            lat = np.empty(cycles)
            t_start = time.perf_counter()
            for k in range(cycles):
                t0 = time.perf_counter()
                q[0] = 0.2 * np.sin(k / 50.0)
                arm.write_goals(q)
                arm.read_positions()
                lat[k] = time.perf_counter() - t0
            total = time.perf_counter() - t_start
            rows.append(_row("bus_cycle_rate", cycles / total, "Hz", ">= 200",
                             cycles / total >= 200,
                             "sync write + sync read of 4 servos, back to back"))
            rows.append(_row("bus_cycle_latency_p50", 1e3 * np.percentile(lat, 50), "ms"))
            rows.append(_row("bus_cycle_latency_p99", 1e3 * np.percentile(lat, 99), "ms",
                             "<= 5", 1e3 * np.percentile(lat, 99) <= 5.0))

            builder = DiagramBuilder()
            system = builder.AddSystem(_TimedArmSystem(arm))
            source = builder.AddSystem(ConstantVectorSource([0.1, 0.0, 0.0, 0.0]))
            builder.Connect(source.get_output_port(), system.get_input_port(0))
            simulator = make_simulator(builder.Build(), real_time_rate=1.0)
            simulator.Initialize()
            simulator.AdvanceTo(sim_seconds)
            starts = np.array(system.starts)
            period = config.control_period_s
            ideal = starts[0] + period * np.arange(len(starts))
            lag = starts - ideal
            jitter = np.diff(starts) - period
            rate = (len(starts) - 1) / (starts[-1] - starts[0])
            rows.append(_row("control_loop_rate", rate, "Hz", f">= {0.95 / period:g}",
                             rate >= 0.95 / period,
                             f"DynamixelArmSystem in a real-time Simulator, period {period} s"))
            rows.append(_row("control_loop_period_jitter_p99",
                             1e3 * np.percentile(np.abs(jitter), 99), "ms", "<= 2",
                             1e3 * np.percentile(np.abs(jitter), 99) <= 2.0,
                             "|interval - period|, wall clock"))
            rows.append(_row("control_loop_max_lag", 1e3 * np.max(np.abs(lag)), "ms",
                             note="largest drift of an update from its ideal time"))
        finally:
            arm.close()
    return rows


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
