"""The record of one slide's sensor streams (frame S, SI units): what a slide produces, the
simulated diagram (:mod:`palpate.diagrams.texture`), the pure-core synthetic slide
(:func:`palpate.systems.texture.synthetic_slide`) and a recorded one alike, and what the features
(:mod:`palpate.systems.texture_features`) read. Its own module, below both, so that the
excitation model and the features need not import each other.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class SlideStreams:
    """Sensor streams of one slide (S frame, SI units), the window of steady sliding and speed.

    t_imu (N,) [s], accel_S / gyro_S / mag_S (N, 3) [m/s^2, rad/s, uT]; t_baro (M,) [s],
    pressure_kPa (M,); window (t0, t1) [s] of the slide at constant speed; speed_m_s along the
    surface; optional p_WE (N, 3) [m], the end effector's position in W at t_imu.
    """

    t_imu: np.ndarray
    accel_S: np.ndarray
    gyro_S: np.ndarray
    mag_S: np.ndarray
    t_baro: np.ndarray
    pressure_kPa: np.ndarray
    window: tuple[float, float]
    speed_m_s: float
    # End-effector positions p_WE (N, 3) [m] in W at t_imu, when known (synthetic slides).
    p_WE: np.ndarray | None = None

    def segment(self, name: str) -> tuple[np.ndarray, float]:
        """(x (n,) or (n, 3), fs [Hz]) of stream ``name`` inside the window."""
        if name == "pressure":
            t, x = self.t_baro, self.pressure_kPa
        else:
            t, x = self.t_imu, {"accel": self.accel_S, "gyro": self.gyro_S,
                                "mag": self.mag_S}[name]
        keep = (t >= self.window[0]) & (t <= self.window[1])
        tt = t[keep]
        if tt.size < 4:
            raise ValueError(f"stream {name}: {tt.size} samples in the sliding window "
                             f"{self.window[0]:.3f}-{self.window[1]:.3f} s; need at least 4")
        fs = 1.0 / float(np.median(np.diff(tt)))
        return np.asarray(x)[keep], fs
