"""Simulated slides as recordings (palpate.io.recordings), so simulated and recorded sets
train the same way: the pure excitation core's slides (:func:`write_synthetic_set`), a
SlideStreams (:func:`recording_from_streams`) and a slide diagram's logs
(:func:`recording_from_logs`). Positions p_WE [m] are the end effector's in W (base frame)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from palpate.diagrams.scenario import Scenario
from palpate.io.recordings import POSITION_COLUMNS, write_recording
from palpate.models.surfaces import get_surface
from palpate.systems.arm_ik import fk_X_WE
from palpate.systems.texture import TEXTURES, ExcitationParams, synthetic_slide

IMU_COLUMNS = ("ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps", "gy_S_radps", "gz_S_radps",
               "mx_S_uT", "my_S_uT", "mz_S_uT")


def recording_columns(t_imu, accel_S, gyro_S, mag_S, t_baro, pressure_kPa, p_WE) -> dict:
    """Recording columns at the IMU's times: the IMU axes, the pressure held from its own
    (slower) samples, and the end-effector position p_WE (n, 3) [m] in W."""
    t_imu, t_baro = np.asarray(t_imu, float), np.asarray(t_baro, float)
    idx = np.clip(np.searchsorted(t_baro, t_imu + 1e-9, side="right") - 1, 0, len(t_baro) - 1)
    cols = {}
    for j, name in enumerate(IMU_COLUMNS):
        src = (accel_S, gyro_S, mag_S)[j // 3]
        cols[name] = np.asarray(src, float)[:, j % 3]
    cols["pressure_kPa"] = np.asarray(pressure_kPa, float)[idx]
    p = np.asarray(p_WE, float)
    for j, name in enumerate(POSITION_COLUMNS):
        cols[name] = p[:, j]
    return cols


def recording_from_streams(streams, *, window: tuple[float, float] | None = None):
    """(t, columns) of a SlideStreams (palpate.systems.slide_streams) with p_WE, cropped to
    ``window`` [s] (default: the whole stream) and started at t = 0."""
    if streams.p_WE is None:
        raise ValueError("the streams hold no end-effector positions")
    cols = recording_columns(streams.t_imu, streams.accel_S, streams.gyro_S, streams.mag_S,
                             streams.t_baro, streams.pressure_kPa, streams.p_WE)
    t = np.asarray(streams.t_imu, float)
    keep = np.ones(t.size, bool) if window is None else (t >= window[0]) & (t <= window[1])
    return t[keep] - t[keep][0], {k: v[keep] for k, v in cols.items()}


def recording_from_logs(logs: dict, window: tuple[float, float]):
    """(t, columns) of a slide's logs (palpate.diagrams.texture.run_texture_slide: simulated or
    hardware station) inside ``window`` [s]; p_WE by forward kinematics of the measured joints."""
    t, a = logs["imu_accel_S"]
    tq, q = logs["arm_position_measured"]
    qi = np.column_stack([np.interp(t, tq, q[:, j]) for j in range(q.shape[1])])
    p = np.stack([np.asarray(fk_X_WE(qq))[:3, 3] for qq in qi])
    tb, pb = logs["pressure_kPa"]
    cols = recording_columns(t, a, logs["imu_gyro_S"][1], logs["imu_mag_S"][1], tb, pb[:, 0], p)
    keep = (t >= window[0]) & (t <= window[1])
    return t[keep] - t[keep][0], {k: v[keep] for k, v in cols.items()}


def write_synthetic_set(out, *, textures: Sequence[str] = ("A", "B", "C", "D"),
                        speeds_m_s: Sequence[float] = (0.01,), forces_N: Sequence[float] = (1.0,),
                        seeds: Sequence[int] = (0, 1, 2), session: str | None = None,
                        surface_name: str = "curved_ramp", x_start: float = 0.17,
                        x_end: float = 0.13, y0: float = 0.0, scenario=None,
                        params=None) -> list[Path]:
    """Simulated slides (palpate.systems.texture.synthetic_slide over the truth surface, with the
    station's sensor models) as recordings ``out/<texture>/[<session>/]v<mm/s>_f<N>_s<seed>.csv``
    for every texture, speed, force and seed (``params``: the excitation model's
    ExcitationParams, default its defaults). Returns the files."""
    scenario = Scenario() if scenario is None else scenario
    surface = get_surface(surface_name)
    files = []
    for name in textures:
        for v in speeds_m_s:
            for fN in forces_N:
                for seed in seeds:
                    st = synthetic_slide(TEXTURES[name], surface, scenario, speed_m_s=float(v),
                                         seed=int(seed), x_start=x_start, x_end=x_end, y0=y0,
                                         force_N=float(fN),
                                         params=params or ExcitationParams())
                    t, cols = recording_from_streams(st)
                    folder = Path(out) / name / (session or "")
                    files.append(write_recording(
                        folder / f"v{v * 1e3:g}_f{fN:g}_s{seed}.csv", t, cols))
    return files


__all__ = ["IMU_COLUMNS", "recording_columns", "recording_from_logs", "recording_from_streams",
           "write_synthetic_set"]
