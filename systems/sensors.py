"""Sensor models of the tactile module: LSM9DS0 MARG and MPL115A2 barometer (thesis 3.2).

Pure numpy cores first (testable without Drake), then thin LeafSystems over them.

Frames (docs/ARCHITECTURE.md): W the arm's base_link (z up), S the MARG frame on the pad
(``tactile_sensor``): when the pad lies flat on a surface, z_S is the outward surface normal, and
at rest the accelerometer reads +g along z_S (the specific force a_WS - g, thesis 3.2.2).

Every reading is sample-and-hold at the sensor's own output data rate: a discrete state updated
periodically, so downstream systems see exactly what a microcontroller polling the chip would.
Noise is seeded per (seed, stream, sample index): the same scenario seed gives the same readings
whatever the order in which systems evaluate.

Datasheet figures used (LSM9DS0, STMicroelectronics, DocID024763; MPL115A2, Freescale):
accelerometer +-2 g at 0.061 mg/LSB; gyroscope +-245 dps at 8.75 mdps/LSB, rate noise density
0.03 dps/sqrt(Hz); magnetometer +-2 gauss at 0.08 mgauss/LSB; 16-bit two's complement outputs;
barometer 50-115 kPa on a 10-bit ADC (65 / 1023 = 0.0635 kPa per count).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem, ValueProducer

# Stream identifiers keep the noise of different sensors independent under one seed.
STREAM_ACCEL, STREAM_GYRO, STREAM_MAG, STREAM_BARO = 1, 2, 3, 4
INT16_MIN, INT16_MAX = -32768, 32767


# ------------------------------------------------------------------------------------------
# Pure cores.

def sample_noise_std(noise_density: float, rate_hz: float) -> float:
    """Per-sample standard deviation of white noise of density ``noise_density`` [u/sqrt(Hz)]
    sampled at ``rate_hz`` [Hz], band-limited to the Nyquist frequency: d * sqrt(rate / 2)."""
    return float(noise_density) * math.sqrt(float(rate_hz) / 2.0)


def quantise_int16(x, lsb: float, full_scale: float) -> np.ndarray:
    """Digitise ``x`` like a 16-bit sensor output: clip to +-full_scale, round to whole LSBs,
    clip to the int16 count range, return in the input's units (counts * lsb)."""
    x = np.clip(np.asarray(x, dtype=float), -full_scale, full_scale)
    counts = np.clip(np.rint(x / lsb), INT16_MIN, INT16_MAX)
    return counts * lsb


class NoiseTable:
    """Standard normal draws z[k] (shape ``(width,)``) of stream ``stream`` under ``seed``,
    generated in blocks of ``block`` samples so that z[k] depends only on (seed, stream, k):
    the same readings whatever order the simulation evaluates them in, at a fraction of the
    cost of one generator per sample."""

    def __init__(self, seed: int, stream: int, width: int, block: int = 1024):
        self.seed, self.stream, self.width, self.block = int(seed), int(stream), width, block
        self._index = -1
        self._rows = np.zeros((block, width))
        self._lists = None

    def _load(self, b: int) -> None:
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, self.stream, 0x5EED, b])
        self._rows = rng.standard_normal((self.block, self.width))
        self._lists = None
        self._index = b

    def __call__(self, k: int) -> np.ndarray:
        b, i = divmod(int(k), self.block)
        if b != self._index:
            self._load(b)
        return self._rows[i]

    def row(self, k: int) -> list[float]:
        """z[k] as a list of Python floats (the same values as ``self(k)``, for scalar code)."""
        b, i = divmod(int(k), self.block)
        if b != self._index:
            self._load(b)
        if self._lists is None:
            self._lists = self._rows.tolist()
        return self._lists[i]


class ThreeAxisModel:
    """One LSM9DS0 channel: reading = Q16(truth + bias + noise), Q16 = :func:`quantise_int16`.

    Noise sample k is drawn from a :class:`NoiseTable` (depends on seed, stream and k only).

    Args:
        full_scale, lsb: range and resolution in channel units (m/s^2, rad/s or uT).
        noise_density: white noise density [units/sqrt(Hz)].
        bias_std: std of the constant bias drawn once per axis from ``seed`` [units].
        rate_hz: output data rate [Hz].
        seed, stream: random source; ``stream`` separates sensors sharing one seed.
        offset: a constant added to the truth before the bias (e.g. a hard-iron offset), (3,).
    """

    def __init__(self, *, full_scale: float, lsb: float, noise_density: float, bias_std: float,
                 rate_hz: float, seed: int, stream: int, offset=(0.0, 0.0, 0.0)):
        self.full_scale = float(full_scale)
        self.lsb = float(lsb)
        self.rate_hz = float(rate_hz)
        self.noise_std = sample_noise_std(noise_density, rate_hz)
        self.seed, self.stream = int(seed), int(stream)
        bias = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(stream), 0xB1A5]).normal(
            0.0, float(bias_std), 3) if bias_std > 0 else np.zeros(3)
        self.bias = bias + np.asarray(offset, dtype=float).reshape(3)
        self._bias = [float(b) for b in self.bias]
        self._noise = NoiseTable(seed, stream, 3)

    @classmethod
    def from_config(cls, cfg, *, seed: int, stream: int, offset=(0.0, 0.0, 0.0)):
        """From an :class:`palpate.diagrams.scenario.ImuAxisConfig`-like object."""
        return cls(full_scale=cfg.full_scale, lsb=cfg.lsb, noise_density=cfg.noise_density,
                   bias_std=getattr(cfg, "bias_std", 0.0), rate_hz=cfg.rate_hz, seed=seed,
                   stream=stream, offset=offset)

    def sample(self, truth, k: int) -> np.ndarray:
        """Reading number ``k`` given the true value ``truth`` (3,) in channel units."""
        return np.array(self.sample_list(truth, k))

    def sample_list(self, truth, k: int) -> list[float]:
        """:meth:`sample` as a list of floats (for the per-sample hot path)."""
        # Per-element Python arithmetic: the same result as quantise_int16 on a 3-vector at a
        # fraction of numpy's per-call overhead (this runs at every sample of the simulation).
        z = self._noise.row(k)
        truth = truth.tolist() if isinstance(truth, np.ndarray) else [float(v) for v in truth]
        fs, lsb, sd = self.full_scale, self.lsb, self.noise_std
        out = []
        for x, b, n in zip(truth, self._bias, z):
            v = x + b + sd * n
            v = fs if v > fs else (-fs if v < -fs else v)
            c = round(v / lsb)
            c = INT16_MAX if c > INT16_MAX else (INT16_MIN if c < INT16_MIN else c)
            out.append(c * lsb)
        return out


def earth_field_W(field_uT: float, inclination_deg: float, north_heading_deg: float
                  ) -> np.ndarray:
    """The earth's magnetic field B_W [uT] in W (z up): horizontal part toward magnetic north
    at ``north_heading_deg`` from x_W about z_W, dipping ``inclination_deg`` below horizontal."""
    inc = math.radians(inclination_deg)
    head = math.radians(north_heading_deg)
    h = field_uT * math.cos(inc)
    return np.array([h * math.cos(head), h * math.sin(head), -field_uT * math.sin(inc)])


def field_in_sensor(R_WS, B_W) -> np.ndarray:
    """The field B_W seen in S: B_S = R_WS^T B_W (before hard-iron offset and digitising)."""
    return np.asarray(R_WS, dtype=float).T @ np.asarray(B_W, dtype=float).reshape(3)


def compressive_force(f_W, R_WS) -> float:
    """Compressive force on the pad [N]: the component along z_S of the contact force f_W on the
    pad (the surface pushes the pad back along z_S, the outward normal), never negative."""
    z_S_W = np.asarray(R_WS, dtype=float)[:, 2]
    return max(0.0, float(np.dot(np.asarray(f_W, dtype=float).reshape(3), z_S_W)))


class BarometerModel:
    """MPL115A2 in the polyurethane: p = baseline + kPa_per_N * F_compressive, plus white noise,
    on a ``bits``-bit ADC spanning [min_kPa, max_kPa] (thesis 3.2.1: the deep pressure sensor).

    The baseline drifts as a seeded random walk (room pressure), advanced by :meth:`step`.
    """

    def __init__(self, *, baseline_kPa: float, kPa_per_N: float, min_kPa: float, max_kPa: float,
                 bits: int, noise_kPa: float, drift_kPa_per_sqrt_s: float, rate_hz: float,
                 seed: int, stream: int = STREAM_BARO):
        self.baseline_kPa = float(baseline_kPa)
        self.kPa_per_N = float(kPa_per_N)
        self.min_kPa, self.max_kPa = float(min_kPa), float(max_kPa)
        self.max_count = (1 << int(bits)) - 1
        self.kPa_per_count = (self.max_kPa - self.min_kPa) / self.max_count
        self.noise_kPa = float(noise_kPa)
        self.drift = float(drift_kPa_per_sqrt_s)
        self.rate_hz = float(rate_hz)
        self.seed, self.stream = int(seed), int(stream)
        self._noise = NoiseTable(seed, stream, 2)  # [white noise, baseline step]

    @classmethod
    def from_config(cls, cfg, *, seed: int):
        return cls(baseline_kPa=cfg.baseline_kPa, kPa_per_N=cfg.kPa_per_N, min_kPa=cfg.min_kPa,
                   max_kPa=cfg.max_kPa, bits=cfg.bits, noise_kPa=cfg.noise_kPa,
                   drift_kPa_per_sqrt_s=cfg.drift_kPa_per_sqrt_s, rate_hz=cfg.rate_hz, seed=seed)

    def true_pressure(self, force_N: float, baseline_kPa: float) -> float:
        """Noise-free pressure [kPa] for a compressive force [N] over ``baseline_kPa``."""
        return baseline_kPa + self.kPa_per_N * max(0.0, float(force_N))

    def adc(self, p_kPa: float) -> float:
        """The ADC's reading of ``p_kPa``: clipped to the range, rounded to whole counts [kPa]."""
        # On Python floats (one sample per call): round() rounds half to even as np.rint does.
        v = (float(p_kPa) - self.min_kPa) / self.kPa_per_count
        if not math.isfinite(v):
            count = float(np.clip(np.rint(v), 0, self.max_count))
        else:
            count = float(min(max(round(v), 0), self.max_count))
        return self.min_kPa + count * self.kPa_per_count

    def step(self, baseline_kPa: float, k: int) -> float:
        """The baseline one sample period after sample ``k`` (random walk)."""
        if self.drift <= 0:
            return baseline_kPa
        return baseline_kPa + self.drift * math.sqrt(1.0 / self.rate_hz) * self._noise.row(k)[1]

    def sample(self, force_N: float, baseline_kPa: float, k: int) -> float:
        """Reading number ``k`` [kPa] for a compressive force [N] and the current baseline."""
        p = self.true_pressure(force_N, baseline_kPa)
        if self.noise_kPa > 0:
            p += self.noise_kPa * self._noise.row(k)[0]
        return self.adc(p)


def contact_on_bodies(contact_results: ContactResults, bodies: set[int], geometries: set
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Total contact force f_W [N] on a set of bodies (indices ``bodies``; their collision
    geometry ids ``geometries``), and the contact point p_WC [m], both in W, from a plant's
    ContactResults. p_WC is the centroid of the contact patches (hydroelastic surface centroids,
    point-pair points) weighted by each contact's force magnitude; NaN when nothing touches.

    Hydroelastic: F_Ac_W acts on the body of geometry M; point pairs: contact_force() acts on
    body B (and its negative on A). Contacts between two of the bodies are skipped.
    """
    f = np.zeros(3)
    p_sum = np.zeros(3)
    w_sum = 0.0
    for i in range(contact_results.num_hydroelastic_contacts()):
        info = contact_results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        m_in, n_in = surface.id_M() in geometries, surface.id_N() in geometries
        if m_in == n_in:
            continue
        F = info.F_Ac_W().translational()
        f += F if m_in else -F
        w = math.sqrt(float(F.dot(F)))     # np.linalg.norm's arithmetic
        p_sum += w * surface.centroid()
        w_sum += w
    for i in range(contact_results.num_point_pair_contacts()):
        info = contact_results.point_pair_contact_info(i)
        a_in, b_in = int(info.bodyA_index()) in bodies, int(info.bodyB_index()) in bodies
        if a_in == b_in:
            continue
        F = info.contact_force()
        f += F if b_in else -F
        w = math.sqrt(float(F.dot(F)))
        p_sum += w * info.contact_point()
        w_sum += w
    p = p_sum / w_sum if w_sum > 0 else np.full(3, np.nan)
    return f, p


# ------------------------------------------------------------------------------------------
# LeafSystems.

class SensorPose(LeafSystem):
    """X_WS of a sensor frame S fixed on body B: input ``body_poses`` (the plant's vector of
    X_WB), output ``X_WS`` (RigidTransform) = X_WB * X_BS."""

    def __init__(self, *, body_index, X_BS: RigidTransform):
        super().__init__()
        self._index = int(body_index)
        self._X_BS = RigidTransform(X_BS)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractOutputPort(
            "X_WS", lambda: AbstractValue.Make(RigidTransform()), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._poses.get_index())})

    def _calc(self, context, output):
        X_WB = self._poses.Eval(context)[self._index]
        output.set_value(X_WB @ self._X_BS)


class PadForce(LeafSystem):
    """Contact on the pad: inputs ``contact_results`` (ContactResults) and ``X_WS``; outputs
    ``f_W`` (3,) [N], the total contact force on the pad bodies in W; ``compression_N`` (1,)
    [N], its compressive part along z_S (:func:`compressive_force`); ``p_WC`` (3,) [m], the
    force-weighted contact centroid in W (NaN without contact), see :func:`contact_on_bodies`.
    """

    def __init__(self, *, bodies, geometries):
        super().__init__()
        self._bodies = {int(b) for b in bodies}
        self._geometries = set(geometries)
        self._results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._pose = self.DeclareAbstractInputPort("X_WS", AbstractValue.Make(RigidTransform()))
        # One pass over the ContactResults per context change, shared by the three outputs.
        self._cache = self.DeclareCacheEntry(
            "pad_contact", ValueProducer(
                allocate=lambda: AbstractValue.Make((np.zeros(3), np.full(3, np.nan))),
                calc=lambda context, value: value.set_value(contact_on_bodies(
                    self._results.Eval(context), self._bodies, self._geometries))),
            {self.input_port_ticket(self._results.get_index())})
        # Prerequisites: the inputs only (not time or other state), so that a value computed
        # for a sensor sample is reused by loggers at the same instant.
        results = {self.input_port_ticket(self._results.get_index())}
        self.DeclareVectorOutputPort("f_W", 3, self._calc_f, prerequisites_of_calc=results)
        self.DeclareVectorOutputPort(
            "compression_N", 1, self._calc_compression,
            prerequisites_of_calc=results | {self.input_port_ticket(self._pose.get_index())})
        self.DeclareVectorOutputPort("p_WC", 3, self._calc_point, prerequisites_of_calc=results)

    def _contact(self, context):
        return self._cache.Eval(context)

    def _calc_f(self, context, output):
        output.SetFromVector(self._contact(context)[0])

    def _calc_point(self, context, output):
        output.SetFromVector(self._contact(context)[1])

    def _calc_compression(self, context, output):
        R_WS = self._pose.Eval(context).rotation().matrix()
        output.SetAtIndex(0, compressive_force(self._contact(context)[0], R_WS))


class _SampledSensor(LeafSystem):
    """Base: discrete state group ``reading`` (size) refreshed every 1/rate_hz and at
    initialization, exported as the output port ``name`` (no direct feedthrough), and a group
    ``aux`` = [k, extra...] holding the sample counter and any model state.

    The initialization event takes sample 0 only when none has been taken (k = 0): it is
    idempotent, so a second ``Initialize()`` (a cloned Context run again) leaves the state and
    the noise index alone."""

    def __init__(self, *, name: str, size: int, rate_hz: float, extra_state: int = 0):
        super().__init__()
        self._reading = self.DeclareDiscreteState(size)
        self._aux = self.DeclareDiscreteState(1 + extra_state)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        self.DeclareStateOutputPort(name, self._reading)

    def _initialise(self, context, discrete_state):
        if context.get_discrete_state(self._aux).value()[0] == 0:
            self._update(context, discrete_state)

    def _update(self, context, discrete_state):
        aux = context.get_discrete_state(self._aux).value()
        k = int(aux[0])
        discrete_state.get_mutable_vector(self._reading).SetFromVector(
            self._read(context, k, aux))
        discrete_state.get_mutable_vector(self._aux).SetFromVector(
            [k + 1, *self._extra(context, k, aux)])

    def _extra(self, context, k, aux):
        return aux[1:]


class Marg(LeafSystem):
    """The LSM9DS0 MARG: three digitised channels in one system (thesis 3.2.2).

    Inputs: ``accel_truth`` (3,) specific force in S [m/s^2] (Drake's Accelerometer),
    ``gyro_truth`` (3,) w_WS_S [rad/s] (Drake's Gyroscope), ``X_WS`` (RigidTransform).
    Outputs: ``imu_accel_S``, ``imu_gyro_S`` (3,): :meth:`ThreeAxisModel.sample` of the truth;
    ``imu_mag_S`` (3,) [uT]: the earth field B_W in S (:func:`field_in_sensor`) plus the
    hard-iron offset (the magnetometer model's ``offset``), noise, range and LSB. Each reading is
    a discrete state group held between samples at its channel's rate; channels sharing a rate
    share one periodic event (a Python event costs ~50 us here, the whole MARG one per sample).
    The initialization event samples only the channels that have taken no sample yet, so it is
    idempotent (a cloned Context initialized again keeps its noise indices).
    """

    _CHANNELS = ("accel", "gyro", "mag")

    def __init__(self, *, accel: ThreeAxisModel, gyro: ThreeAxisModel, mag: ThreeAxisModel,
                 B_W):
        super().__init__()
        self.models = {"accel": accel, "gyro": gyro, "mag": mag}
        self.B_W = np.asarray(B_W, dtype=float).reshape(3)
        self._accel = self.DeclareVectorInputPort("accel_truth", 3)
        self._gyro = self.DeclareVectorInputPort("gyro_truth", 3)
        self._pose = self.DeclareAbstractInputPort("X_WS", AbstractValue.Make(RigidTransform()))
        self._groups = {c: self.DeclareDiscreteState(3) for c in self._CHANNELS}
        self._count = self.DeclareDiscreteState(3)  # samples taken per channel
        by_rate: dict[float, list[str]] = {}
        for c in self._CHANNELS:
            by_rate.setdefault(self.models[c].rate_hz, []).append(c)
        for rate, channels in by_rate.items():
            self.DeclarePeriodicDiscreteUpdateEvent(
                1.0 / rate, 0.0, lambda ctx, ds, chs=tuple(channels): self._update(ctx, ds, chs))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        for c, port in zip(self._CHANNELS, ("imu_accel_S", "imu_gyro_S", "imu_mag_S")):
            self.DeclareStateOutputPort(port, self._groups[c])

    def _truth(self, context, channel: str):
        if channel == "accel":
            return self._accel.Eval(context)
        if channel == "gyro":
            return self._gyro.Eval(context)
        R_WS = self._pose.Eval(context).rotation().matrix()
        return field_in_sensor(R_WS, self.B_W)

    def _initialise(self, context, discrete_state):
        counts = context.get_discrete_state(self._count).value()
        fresh = tuple(c for i, c in enumerate(self._CHANNELS) if counts[i] == 0)
        if fresh:
            self._update(context, discrete_state, fresh)

    def _update(self, context, discrete_state, channels):
        # Read the counters from the values being built: events of other rates at the same time
        # have already advanced their own channels' counters there.
        counts = discrete_state.get_vector(self._count).value().tolist()
        for c in channels:
            i = self._CHANNELS.index(c)
            k = int(counts[i])
            discrete_state.get_mutable_vector(self._groups[c]).SetFromVector(
                self.models[c].sample_list(self._truth(context, c), k))
            counts[i] = k + 1
        discrete_state.get_mutable_vector(self._count).SetFromVector(counts)


class Barometer(_SampledSensor):
    """MPL115A2: input ``compression_N`` (1,) [N]; output ``pressure_kPa`` (1,), the
    :class:`BarometerModel` reading held at its rate; the drifting baseline is discrete state."""

    def __init__(self, model: BarometerModel, *, name: str = "pressure_kPa"):
        self.model = model
        super().__init__(name=name, size=1, rate_hz=model.rate_hz, extra_state=1)
        self._force = self.DeclareVectorInputPort("compression_N", 1)

    def _read(self, context, k, aux):
        baseline = aux[1] if k > 0 else self.model.baseline_kPa
        return [self.model.sample(self._force.Eval(context)[0], baseline, k)]

    def _extra(self, context, k, aux):
        baseline = aux[1] if k > 0 else self.model.baseline_kPa
        return [self.model.step(baseline, k)]


__all__ = [
    "Barometer", "BarometerModel", "Marg", "PadForce", "SensorPose", "NoiseTable",
    "ThreeAxisModel", "compressive_force", "contact_on_bodies", "earth_field_W",
    "field_in_sensor", "quantise_int16", "sample_noise_std",
]
