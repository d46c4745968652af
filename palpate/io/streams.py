"""A survey's logged signals as CSV files (``DIR/streams/``, one file per device, and the README
that names every column with its unit and frame)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from palpate.diagrams.survey import LOG_PERIOD_S
from palpate.systems.probe_controller import PHASES

STREAMS_README = """# Survey streams

One CSV file per device, a header row naming each column with its unit, one row every
{period_ms:g} ms of simulated time (the IMU's rate; sample-and-hold sensors repeat their last
sample between updates). CSV because every tool a robotics user reaches for opens it directly
(PlotJuggler, pandas, MATLAB/Octave, a spreadsheet) without our code; at {period_ms:g} ms a 5x5
survey is a few MB. Frames: W base, E end effector, S sensor (docs/ARCHITECTURE.md).

- `arm.csv`: `t_s`, `q1..q4_measured_rad` (present positions), `q1..q4_command_rad` (goal
  positions sent), `x_E_m,y_E_m,z_E_m` (end effector in W by forward kinematics of the measured
  positions), `phase` (probe controller phase: {phases}).
- `imu.csv`: `t_s`, `ax,ay,az_S_mps2` (accelerometer, specific force in S), `gx,gy,gz_S_radps`
  (gyroscope, w_WS_S), `mx,my,mz_S_uT` (magnetometer).
- `barometer.csv`: `t_s`, `pressure_kPa`, `excess_kPa` (over the detector's tracked baseline),
  `in_contact` (contact detector, 0/1).
- `fusion.csv`: `t_s`, `qw,qx,qy,qz` (Madgwick estimate q_NS, S to the filter's earth frame N,
  NWU); `R_WN` of the alignment is in `../report/metrics.json`.
- `truth.csv` (simulation only): `t_s`, `x_F_m,y_F_m,z_F_m` (true pad-face centre in W),
  `R_WS_00..R_WS_22` (true sensor orientation in W, row-major), `fx,fy,fz_W_N` (contact force on
  the pad in W), `compression_N` (its compressive part along z_S, the barometer's input),
  `x_C_m,y_C_m,z_C_m` (force-weighted centroid of the pad's contact patches in W; NaN when free).
"""


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]) -> None:
    data = np.column_stack([np.asarray(c, float).reshape(len(columns[0]), -1) for c in columns])

    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    path.write_text(buf.getvalue(), encoding="utf-8")


def write_streams(folder: Path, logs: dict) -> list[str]:
    """Write the logged signals as CSV files (see STREAMS_README); returns the file names."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def get(name):
        return logs[name] if name in logs else (None, None)

    t, q = get("arm_position_measured")
    _, qc = get("arm_position_command")
    _, X = get("X_WE")
    _, ph = get("phase")
    n = min(len(t), len(qc), len(X), len(ph))
    _write_csv(folder / "arm.csv",
               ["t_s"] + [f"q{i}_measured_rad" for i in range(1, 5)]
               + [f"q{i}_command_rad" for i in range(1, 5)] + ["x_E_m", "y_E_m", "z_E_m", "phase"],
               [t[:n], q[:n], qc[:n], X[:n, :3], ph[:n]])
    written.append("arm.csv")
    t, a = get("imu_accel_S")
    _, g = get("imu_gyro_S")
    _, m = get("imu_mag_S")
    n = min(len(t), len(g), len(m))
    _write_csv(folder / "imu.csv",
               ["t_s", "ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps", "gy_S_radps",
                "gz_S_radps", "mx_S_uT", "my_S_uT", "mz_S_uT"], [t[:n], a[:n], g[:n], m[:n]])
    written.append("imu.csv")
    t, p = get("pressure_kPa")
    _, e = get("pressure_excess_kPa")
    _, c = get("in_contact")
    n = min(len(t), len(e), len(c))
    _write_csv(folder / "barometer.csv", ["t_s", "pressure_kPa", "excess_kPa", "in_contact"],
               [t[:n], p[:n], e[:n], c[:n]])
    written.append("barometer.csv")
    t, qn = get("q_NS")
    _write_csv(folder / "fusion.csv", ["t_s", "qw", "qx", "qy", "qz"], [t, qn])
    written.append("fusion.csv")
    if "sim_X_WF_true" in logs:
        t, F = logs["sim_X_WF_true"]
        _, S = logs["sim_X_WS_true"]
        _, f = logs.get("sim_pad_force_N", (None, np.full((len(t), 3), np.nan)))
        _, cn = logs.get("sim_pad_compression_N", (None, np.full((len(t), 1), np.nan)))
        _, pc = logs.get("sim_contact_point_W", (None, np.full((len(t), 3), np.nan)))
        n = min(len(t), len(S), len(f), len(cn), len(pc))
        _write_csv(folder / "truth.csv",
                   ["t_s", "x_F_m", "y_F_m", "z_F_m"]
                   + [f"R_WS_{i}{j}" for i in range(3) for j in range(3)]
                   + ["fx_W_N", "fy_W_N", "fz_W_N", "compression_N", "x_C_m", "y_C_m", "z_C_m"],
                   [t[:n], F[:n, :3], S[:n, 3:], f[:n], cn[:n], pc[:n]])
        written.append("truth.csv")
    (folder / "README.md").write_text(STREAMS_README.format(
        period_ms=LOG_PERIOD_S * 1e3,
        phases=", ".join(f"{i} {p}" for i, p in enumerate(PHASES))), encoding="utf-8")
    return written
