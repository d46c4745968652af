"""Contact detection from the tactile module's barometer, optionally confirmed by the IMU settling.

Thesis chapter 5 (figures 5.3-5.5): the barometer sealed in the polyurethane pad reads a pressure
step while the pad is pressed on the surface, and the accelerometer and gyroscope "become stable
when the sensing module comes into contact with the surface and stops its movement".  This module
turns those two observations into a detector:

- **Baseline tracking.**  Out of contact the baseline follows the barometer with a first-order
  low-pass filter of time constant ``baseline_tau_s`` (it absorbs weather, temperature and
  polyurethane creep drifts far slower than a probe); in contact the baseline is frozen, so a
  long press does not become the new zero.
- **Threshold with hysteresis.**  Contact starts when the excess pressure ``p - baseline`` stays at
  or above ``on_kPa`` for ``on_samples`` consecutive samples (a single noise spike does not
  trigger), and ends when it stays below ``off_kPa`` (< ``on_kPa``) for ``off_samples`` samples.
- **IMU settling (optional).**  The pad is *settled* once the gyroscope norm ``|w_WS_S|`` has
  stayed below ``still_gyro_rad_s`` for ``settle_s``.  ``confirmed`` is contact AND settled
  (or just contact when ``require_settle`` is false).

Units: kPa, rad/s, seconds.  The gyroscope reading is in the sensor frame S (its norm is frame
independent).  The pure core is :func:`detector_step` over a :class:`DetectorState`; the Drake
wrapper is :class:`ContactDetector`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from palpate.checks import check_nonnegative, check_positive
from palpate.errors import input_error


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Parameters of the barometric contact detector (thesis figs 5.3-5.5)."""

    # Excess pressure over the baseline that starts a contact [kPa].  The MPL115A2 resolves
    # about 0.0635 kPa per count; 0.3 kPa is about 5 counts, well above its noise.
    on_kPa: float = 0.3
    # Excess pressure under which a contact ends [kPa] (hysteresis: off < on).
    off_kPa: float = 0.15
    # Consecutive samples at or above on_kPa needed to start a contact.
    on_samples: int = 2
    # Consecutive samples below off_kPa needed to end a contact.
    off_samples: int = 2
    # Time constant of the out-of-contact baseline low-pass filter [s].
    baseline_tau_s: float = 2.0
    # Gyroscope norm under which the pad counts as still [rad/s].
    still_gyro_rad_s: float = 0.05
    # How long the pad must stay still to count as settled [s].
    settle_s: float = 0.15
    # Whether `confirmed` needs the IMU to have settled as well as the pressure threshold.
    require_settle: bool = False

    def __post_init__(self):
        where = "contact detector config"
        check_positive(self, ("on_kPa", "off_kPa", "baseline_tau_s", "still_gyro_rad_s"),
                       where=where)
        if not self.off_kPa < self.on_kPa:
            raise input_error(f"off_kPa ({self.off_kPa}) is not below on_kPa ({self.on_kPa})",
                              where=where, fix="set off_kPa < on_kPa to get hysteresis")
        for name in ("on_samples", "off_samples"):
            if int(getattr(self, name)) < 1:
                raise input_error(f"{name} is {getattr(self, name)!r}", where=where,
                                  fix=f"set {name} >= 1")
        check_nonnegative(self, ("settle_s",), where=where)


@dataclasses.dataclass(frozen=True)
class DetectorState:
    """State of the detector after a sample (all pressures in kPa, times in s)."""

    initialized: bool = False
    baseline_kPa: float = 0.0
    in_contact: bool = False
    run_above: int = 0        # consecutive samples >= on_kPa (while out of contact)
    run_below: int = 0        # consecutive samples < off_kPa (while in contact)
    still_since_s: float = float("nan")  # time the gyro norm last went below the threshold
    settled: bool = False
    last_t: float = float("nan")
    excess_kPa: float = 0.0

    def to_vector(self) -> np.ndarray:
        """The fields in declaration order (bools as 0/1): the Drake discrete state."""
        return np.array([float(getattr(self, name)) for name in _STATE_FIELDS])

    @staticmethod
    def from_vector(v: np.ndarray) -> "DetectorState":
        """The state of a :meth:`to_vector` vector, each field read back by name and type."""
        return DetectorState(**{name: _FROM_FLOAT[kind](v[i])
                                for i, (name, kind) in enumerate(_STATE_FIELDS.items())})


#: DetectorState's fields in order -> their type name (the layout of its vector).
_STATE_FIELDS = {f.name: f.type for f in dataclasses.fields(DetectorState)}
_FROM_FLOAT = {"bool": lambda x: bool(x > 0.5), "int": lambda x: int(round(x)), "float": float}
STATE_SIZE = len(_STATE_FIELDS)


def detector_step(config: DetectorConfig, state: DetectorState, t: float, pressure_kPa: float,
                  gyro_S: np.ndarray | None = None) -> DetectorState:
    """Advance the detector by one barometer sample at time ``t`` [s].

    Args:
        config: thresholds and time constants.
        state: the state after the previous sample (``DetectorState()`` at start).
        t: sample time [s], non-decreasing.
        pressure_kPa: barometer reading [kPa].  A non-finite sample is ignored (state unchanged
            apart from the IMU part).
        gyro_S: gyroscope reading w_WS_S [rad/s] (3,), or None when no IMU is wired.
    Returns:
        The new state; ``in_contact``, ``settled`` and ``excess_kPa`` describe this sample.
    """
    s = state
    # IMU settling: time since the gyro norm last dropped under the threshold.
    still_since, settled = s.still_since_s, s.settled
    if gyro_S is not None:
        # Scalar arithmetic (one sample per call): the norm as numpy computes it, sqrt(g . g).
        g = np.asarray(gyro_S, dtype=float).reshape(-1)
        if (all(map(math.isfinite, g.tolist()))
                and math.sqrt(float(g.dot(g))) < config.still_gyro_rad_s):
            if not math.isfinite(still_since):
                still_since = t
            settled = (t - still_since) >= config.settle_s - 1e-12
        else:
            still_since, settled = float("nan"), False

    if not math.isfinite(pressure_kPa):
        return dataclasses.replace(s, still_since_s=still_since, settled=settled, last_t=t)
    p = float(pressure_kPa)
    if not s.initialized:
        return DetectorState(initialized=True, baseline_kPa=p, in_contact=False, run_above=0,
                             run_below=0, still_since_s=still_since, settled=settled, last_t=t,
                             excess_kPa=0.0)

    baseline = s.baseline_kPa
    excess = p - baseline
    in_contact, above, below = s.in_contact, s.run_above, s.run_below
    if not in_contact:
        above = above + 1 if excess >= config.on_kPa else 0
        if above >= config.on_samples:
            in_contact, above, below = True, 0, 0
        elif above == 0:
            # Only clearly-out-of-contact samples move the baseline (first-order low-pass).
            dt = t - s.last_t if math.isfinite(s.last_t) else 0.0
            alpha = 1.0 - np.exp(-max(dt, 0.0) / config.baseline_tau_s)
            baseline = baseline + alpha * (p - baseline)
    else:
        below = below + 1 if excess < config.off_kPa else 0
        if below >= config.off_samples:
            in_contact, above, below = False, 0, 0
    return DetectorState(initialized=True, baseline_kPa=baseline, in_contact=in_contact,
                         run_above=above, run_below=below, still_since_s=still_since,
                         settled=settled, last_t=t, excess_kPa=p - baseline)


def confirmed(config: DetectorConfig, state: DetectorState) -> bool:
    """Contact confirmed: pressure contact and (when required) a settled IMU."""
    return state.in_contact and (state.settled or not config.require_settle)


def detect_series(config: DetectorConfig, t: np.ndarray, pressure_kPa: np.ndarray,
                  gyro_S: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Run the detector over recorded arrays; returns per-sample ``in_contact``, ``settled``,
    ``confirmed``, ``baseline_kPa`` and ``excess_kPa`` (used by tests and reports)."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(pressure_kPa, dtype=float)
    n = len(t)
    out = {k: np.zeros(n, dtype=bool) for k in ("in_contact", "settled", "confirmed")}
    out["baseline_kPa"] = np.zeros(n)
    out["excess_kPa"] = np.zeros(n)
    s = DetectorState()
    for i in range(n):
        s = detector_step(config, s, t[i], p[i], None if gyro_S is None else gyro_S[i])
        out["in_contact"][i] = s.in_contact
        out["settled"][i] = s.settled
        out["confirmed"][i] = confirmed(config, s)
        out["baseline_kPa"][i] = s.baseline_kPa
        out["excess_kPa"][i] = s.excess_kPa
    return out


class ContactDetector(LeafSystem):
    """Drake wrapper of :func:`detector_step`, sampling its inputs every ``period_s``.

    Input ports:
        pressure_kPa (1,): barometer [kPa] (the station's port of the same name).
        imu_gyro_S (3,): gyroscope w_WS_S [rad/s]; optional (leave unconnected to skip settling).
    Output ports:
        in_contact (1,): 1.0 while the pressure hysteresis says contact.
        contact_confirmed (1,): in_contact and (if required) the IMU has settled.
        imu_settled (1,): 1.0 once |w_WS_S| stayed below the threshold for settle_s.
        pressure_excess_kPa (1,): pressure over the tracked baseline [kPa].
        baseline_kPa (1,): the tracked out-of-contact baseline [kPa].
    """

    def __init__(self, config: DetectorConfig = DetectorConfig(), period_s: float = 0.01):
        super().__init__()
        self._config = config
        self._pressure = self.DeclareVectorInputPort("pressure_kPa", 1)
        self._gyro = self.DeclareVectorInputPort("imu_gyro_S", 3)
        self._state = self.DeclareDiscreteState(DetectorState().to_vector())
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        # The state as a DetectorState, once per update (a cache entry of the discrete state):
        # the five outputs, evaluated at every control tick and logged sample, read its fields.
        self._state_entry = self.DeclareCacheEntry(
            "the detector state of the discrete state",
            ValueProducer(allocate=lambda: AbstractValue.Make(DetectorState()),
                          calc=lambda context, value: value.set_value(self.state(context))),
            {self.xd_ticket()})
        for name, fn in (("in_contact", lambda s: s.in_contact),
                         ("contact_confirmed", lambda s: confirmed(config, s)),
                         ("imu_settled", lambda s: s.settled),
                         ("pressure_excess_kPa", lambda s: s.excess_kPa),
                         ("baseline_kPa", lambda s: s.baseline_kPa)):
            self.DeclareVectorOutputPort(
                name, 1, lambda context, output, fn=fn: output.SetAtIndex(
                    0, float(fn(self._state_entry.Eval(context)))),
                prerequisites_of_calc={self._state_entry.ticket()})

    def state(self, context) -> DetectorState:
        """The detector state held in ``context``."""
        return DetectorState.from_vector(context.get_discrete_state(self._state).value())

    def _update(self, context, discrete_state):
        gyro = self._gyro.Eval(context) if self._gyro.HasValue(context) else None
        s = detector_step(self._config, self.state(context), context.get_time(),
                          float(self._pressure.Eval(context)[0]), gyro)
        discrete_state.get_mutable_vector(self._state).SetFromVector(s.to_vector())
