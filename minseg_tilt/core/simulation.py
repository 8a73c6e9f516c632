"""
Simulated MinSeg: a scripted lab session seen through an MPU-6050 sensor model.

Kinematics (the tilt plane): world Y is horizontal, Z up. The body axes in the world are
y_b = (cos θ, sin θ) and z_b = (-sin θ, cos θ), so θ = 0 lies flat and θ = -π/2 stands on
the wheels (a_y = -g), as in the lab's Figure 3.2. The IMU sits ``imu_height`` above the
wheel axle when standing, p = axle - h·y_b, and the axle moves horizontally by s(t) (the
sideways shaking of Task 8). The accelerometer measures the specific force
f = p'' + (0, g) along the body axes, a_y = f·y_b and a_z = f·z_b (a_x = 0); the gyro
measures ω_x = dθ/dt (ω_y = ω_z = 0).

The true angle is C2 everywhere: segments join with zero rate and zero angular
acceleration (quintic moves, oscillations under a quintic envelope), so the rate and the
angular acceleration are exact derivatives of the angle.

The counts carry the errors of the lab: gyro bias (Preparation 8), white noise, the
accelerometer's mounting offsets, 16-bit quantisation and clipping at the full scale
(Task 7: a gyro beyond ±250 °/s reads exactly -32768 or +32767).
"""

from dataclasses import dataclass
import math
from typing import Iterator, Union

from minseg_tilt.core.protocol import RawSample
from minseg_tilt.core.scaling import (
    accel_counts_per_m_s2, gyro_counts_per_rad_s, INT16_MAX, INT16_MIN, STANDARD_GRAVITY)
import numpy as np

SEQ_MODULUS = 2 ** 16
T_US_MODULUS = 2 ** 32
QUANTISATION_STD_COUNTS = 1.0 / math.sqrt(12.0)  # rounding to integer counts
_BLOCK = 256  # samples computed per vectorised step, by simulate() and the generator alike


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the quintic S(u) = 10u³ - 15u⁴ + 6u⁵ and its first two derivatives in u.

    u is clipped to [0, 1]; S has zero slope and curvature at both ends.
    """
    u = np.clip(u, 0.0, 1.0)
    s = u ** 3 * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u ** 2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


def _envelope(tau: np.ndarray, duration: float, ramp: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return w(τ), w', w'': 0 at both ends, quintic ramps of ``ramp`` s, 1 in between."""
    up, dup, ddup = _smoothstep(tau / ramp)
    down, ddown, dddown = _smoothstep((duration - tau) / ramp)
    dup, ddup = dup / ramp, ddup / ramp ** 2
    ddown, dddown = -ddown / ramp, dddown / ramp ** 2
    w = up * down
    dw = dup * down + up * ddown
    ddw = ddup * down + 2.0 * dup * ddown + up * dddown
    return w, dw, ddw


def _modulated_sine(tau: np.ndarray, duration: float, ramp: float, frequency: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return x = w(τ)·sin(2πfτ) and its first two derivatives in τ (unit amplitude)."""
    w, dw, ddw = _envelope(tau, duration, ramp)
    omega = 2.0 * math.pi * frequency
    sin, cos = np.sin(omega * tau), np.cos(omega * tau)
    x = w * sin
    dx = dw * sin + w * omega * cos
    ddx = ddw * sin + 2.0 * dw * omega * cos - w * omega ** 2 * sin
    return x, dx, ddx


def _check_duration(duration: float) -> None:
    if not duration > 0.0:
        raise ValueError(f'segment duration must be positive, got {duration} s')


def _check_ramp(duration: float, ramp: float) -> None:
    if not 0.0 < ramp <= duration / 2.0:
        raise ValueError(f'ramp must be in (0, duration/2], got {ramp} s for {duration} s')


_Motion = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Hold:
    """Keep the angle reached so far, still, for ``duration`` s."""

    name: str
    duration: float

    def __post_init__(self) -> None:
        _check_duration(self.duration)

    def end_angle(self, start: float) -> float:
        """Return the angle (rad) at the end of the segment started at ``start`` rad."""
        return start

    def evaluate(self, tau: np.ndarray, start: float) -> _Motion:
        """Return θ (rad), θ' (rad/s), θ'' (rad/s²), axle acceleration (m/s²) at τ s."""
        zero = np.zeros_like(tau)
        return np.full_like(tau, start), zero, zero, zero


@dataclass(frozen=True)
class Move:
    """
    Rotate smoothly (quintic, rest to rest) to ``to_angle`` rad in ``duration`` s.

    The peak rate is 1.875·Δθ/duration.
    """

    name: str
    duration: float
    to_angle: float

    def __post_init__(self) -> None:
        _check_duration(self.duration)

    def end_angle(self, start: float) -> float:
        """Return the angle (rad) at the end of the segment: ``to_angle``."""
        return self.to_angle

    def evaluate(self, tau: np.ndarray, start: float) -> _Motion:
        """Return θ (rad), θ' (rad/s), θ'' (rad/s²), axle acceleration (m/s²) at τ s."""
        s, ds, dds = _smoothstep(tau / self.duration)
        delta = self.to_angle - start
        return (start + delta * s, delta * ds / self.duration,
                delta * dds / self.duration ** 2, np.zeros_like(tau))


@dataclass(frozen=True)
class Sway:
    """
    Tilt back and forth around the angle reached so far (the lab's Task 6).

    θ = θ0 + amplitude·w(τ)·sin(2π·frequency·τ), amplitude in rad, frequency in Hz, w a
    quintic envelope ramping over ``ramp`` s at both ends.
    """

    name: str
    duration: float
    amplitude: float
    frequency: float
    ramp: float

    def __post_init__(self) -> None:
        _check_duration(self.duration)
        _check_ramp(self.duration, self.ramp)

    def end_angle(self, start: float) -> float:
        """Return the angle (rad) at the end of the segment: back at ``start``."""
        return start

    def evaluate(self, tau: np.ndarray, start: float) -> _Motion:
        """Return θ (rad), θ' (rad/s), θ'' (rad/s²), axle acceleration (m/s²) at τ s."""
        x, dx, ddx = _modulated_sine(tau, self.duration, self.ramp, self.frequency)
        a = self.amplitude
        return start + a * x, a * dx, a * ddx, np.zeros_like(tau)


@dataclass(frozen=True)
class Shake:
    """
    Move the axle sideways at a constant tilt (the lab's Task 8).

    s(τ) = (peak_accel/ω²)·w(τ)·sin(ωτ) with ω = 2π·frequency (Hz), so the axle's
    horizontal acceleration peaks near ``peak_accel`` m/s²; w ramps over ``ramp`` s.
    """

    name: str
    duration: float
    peak_accel: float
    frequency: float
    ramp: float

    def __post_init__(self) -> None:
        _check_duration(self.duration)
        _check_ramp(self.duration, self.ramp)

    def end_angle(self, start: float) -> float:
        """Return the angle (rad) at the end of the segment: unchanged."""
        return start

    def evaluate(self, tau: np.ndarray, start: float) -> _Motion:
        """Return θ (rad), θ' (rad/s), θ'' (rad/s²), axle acceleration (m/s²) at τ s."""
        _, _, ddx = _modulated_sine(tau, self.duration, self.ramp, self.frequency)
        displacement = self.peak_accel / (2.0 * math.pi * self.frequency) ** 2
        zero = np.zeros_like(tau)
        return np.full_like(tau, start), zero, zero, displacement * ddx


Segment = Union[Hold, Move, Sway, Shake]


@dataclass(frozen=True)
class Kinematics:
    """True motion at sample times: angle (rad), rate (rad/s), angular accel (rad/s²)."""

    theta: np.ndarray
    rate: np.ndarray
    angular_accel: np.ndarray
    axle_accel: np.ndarray  # m/s², horizontal, along world Y


@dataclass(frozen=True)
class Session:
    """
    A scripted sequence of segments, played from ``start_angle`` rad at t = 0.

    ``imu_height`` is the IMU's height above the wheel axle when standing (m). Before 0 the
    session is at its start, after its end it holds the last state.
    """

    name: str
    segments: tuple[Segment, ...]
    start_angle: float = 0.0
    imu_height: float = 0.1

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError('a session needs at least one segment')

    @property
    def duration(self) -> float:
        """Return the length of the session in seconds."""
        return float(sum(segment.duration for segment in self.segments))

    def _starts(self) -> tuple[list[float], list[float]]:
        times, angles = [0.0], [self.start_angle]
        for segment in self.segments:
            times.append(times[-1] + segment.duration)
            angles.append(segment.end_angle(angles[-1]))
        return times, angles

    def timeline(self) -> list[tuple[str, float, float]]:
        """Return (name, start s, end s) for every segment, in order."""
        times, _ = self._starts()
        return [(segment.name, times[i], times[i + 1])
                for i, segment in enumerate(self.segments)]

    def kinematics(self, t: np.ndarray) -> Kinematics:
        """Return the true motion at session times t (s)."""
        t = np.asarray(t, dtype=float)
        times, angles = self._starts()
        index = np.clip(np.searchsorted(times[1:], t, side='right'), 0, len(self.segments) - 1)
        out = [np.zeros_like(t) for _ in range(4)]
        for i, segment in enumerate(self.segments):
            mask = index == i
            if not mask.any():
                continue
            tau = np.clip(t[mask] - times[i], 0.0, segment.duration)
            for array, values in zip(out, segment.evaluate(tau, angles[i])):
                array[mask] = values
        return Kinematics(*out)

    def specific_force(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the specific force (a_y, a_z) in m/s² along the body axes at the IMU.

        p = axle - h·(cos θ, sin θ), f = p'' + (0, g), a_y = f·y_b, a_z = f·z_b.
        """
        theta, rate, accel = kinematics.theta, kinematics.rate, kinematics.angular_accel
        h = self.imu_height
        cos, sin = np.cos(theta), np.sin(theta)
        p_yy = kinematics.axle_accel + h * (cos * rate ** 2 + sin * accel)
        p_zz = h * (sin * rate ** 2 - cos * accel)
        f_y, f_z = p_yy, p_zz + STANDARD_GRAVITY
        return f_y * cos + f_z * sin, -f_y * sin + f_z * cos


def lab_session(imu_height: float = 0.1) -> Session:
    """
    Return the scripted 60 s lab session (see the module docstring for the frame).

    Flat and still (bias visible), stand up to -90°, stand, slow tilting ±25° at 0.2 Hz
    (Task 6), a fast rotation to -10° peaking at 375 °/s (Task 7: the gyro clips, so its
    integral keeps an error) and a slow one back, sideways shaking at 3 m/s², 2 Hz while
    standing (Task 8), lie down, flat and still.
    """
    standing = -math.pi / 2.0
    return Session('lab', (
        Hold('flat', 10.0),
        Move('stand up', 2.0, standing),
        Hold('standing', 4.0),
        Sway('slow tilting', 15.0, math.radians(25.0), 0.2, 1.0),
        Hold('standing', 2.0),
        Move('fast rotation', 0.4, math.radians(-10.0)),
        Hold('tipped', 0.6),
        Move('tilt back', 1.5, standing),
        Hold('standing', 3.0),
        Shake('sideways shaking', 8.0, 3.0, 2.0, 0.5),
        Hold('standing', 2.0),
        Move('lie down', 2.0, 0.0),
        Hold('flat', 9.5),
    ), imu_height=imu_height)


def still_session(duration_s: float = 10.0, angle: float = 0.0) -> Session:
    """Return a session lying still at ``angle`` rad (flat by default) for ``duration_s`` s."""
    return Session('still', (Hold('still', duration_s),), start_angle=angle)


@dataclass(frozen=True)
class SensorModel:
    """
    MPU-6050 error model, in the units the fields name.

    Defaults: the lab's gyro bias of 70 counts on x (Preparation 8); the datasheet's noise
    densities, 0.005 °/s/√Hz (gyro) and 400 µg/√Hz (accelerometer), taken as white with a
    noise bandwidth equal to the sample rate, so one sample's standard deviation is
    density·√rate; accelerometer mounting offsets in counts; full scales ±250 °/s and ±4 g;
    a constant die temperature. Counts are rounded to integers and clipped to int16.
    """

    gyro_bias_counts: tuple[float, float, float] = (70.0, 0.0, 0.0)
    gyro_noise_density_dps: float = 0.005  # °/s/√Hz
    accel_noise_density_ug: float = 400.0  # µg/√Hz
    accel_offset_counts: tuple[float, float, float] = (0.0, 120.0, -200.0)
    gyro_full_scale_dps: int = 250
    accel_full_scale_g: int = 4
    temperature_c: float = 30.0

    def __post_init__(self) -> None:
        gyro_counts_per_rad_s(self.gyro_full_scale_dps)
        accel_counts_per_m_s2(self.accel_full_scale_g)
        if len(self.gyro_bias_counts) != 3 or len(self.accel_offset_counts) != 3:
            raise ValueError('gyro_bias_counts and accel_offset_counts need three values')
        if not (self.gyro_noise_density_dps >= 0.0 and self.accel_noise_density_ug >= 0.0):
            raise ValueError('noise densities must be non-negative')

    @property
    def gyro_scale(self) -> float:
        """Return gyro counts per rad/s."""
        return gyro_counts_per_rad_s(self.gyro_full_scale_dps)

    @property
    def accel_scale(self) -> float:
        """Return accelerometer counts per m/s²."""
        return accel_counts_per_m_s2(self.accel_full_scale_g)

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """Return the gyro bias in rad/s (x, y, z)."""
        return tuple(b / self.gyro_scale for b in self.gyro_bias_counts)

    @property
    def accel_offset(self) -> tuple[float, float, float]:
        """Return the accelerometer offsets in m/s² (x, y, z)."""
        return tuple(b / self.accel_scale for b in self.accel_offset_counts)

    @property
    def temperature_raw(self) -> int:
        """Return the TEMP_OUT register value for ``temperature_c`` (°C = raw/340 + 36.53)."""
        return int(round((self.temperature_c - 36.53) * 340.0))

    def gyro_noise_std(self, rate_hz: float, *, with_quantisation: bool = False) -> float:
        """
        Return the gyro noise standard deviation of one sample (rad/s) at rate_hz.

        White noise only, or with the rounding to counts added (variance 1/12 count²).
        """
        white = math.radians(self.gyro_noise_density_dps) * math.sqrt(rate_hz)
        return _with_rounding(white, self.gyro_scale, with_quantisation)

    def accel_noise_std(self, rate_hz: float, *, with_quantisation: bool = False) -> float:
        """
        Return the accelerometer noise standard deviation of one sample (m/s²), per axis.

        White noise only, or with the rounding to counts added (variance 1/12 count²).
        """
        white = self.accel_noise_density_ug * 1e-6 * STANDARD_GRAVITY * math.sqrt(rate_hz)
        return _with_rounding(white, self.accel_scale, with_quantisation)


def _with_rounding(white: float, counts_per_unit: float, with_quantisation: bool) -> float:
    if not with_quantisation:
        return white
    return math.hypot(white, QUANTISATION_STD_COUNTS / counts_per_unit)


def _clip_int16(values: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(values), INT16_MIN, INT16_MAX).astype(np.int16)


@dataclass(frozen=True)
class _Block:
    t: np.ndarray
    truth: np.ndarray
    rate: np.ndarray
    counts: np.ndarray
    seq: np.ndarray
    t_us: np.ndarray


class _BlockSource:
    """Compute samples in fixed blocks of _BLOCK, so every consumer sees identical numbers."""

    def __init__(self, session: Session, rate_hz: float, model: SensorModel, seed: int,
                 loop: bool, seq_start: int, t_us_start: int) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f'rate must be positive, got {rate_hz} Hz')
        self.session, self.rate_hz, self.model = session, float(rate_hz), model
        self.loop, self.seq_start, self.t_us_start = loop, seq_start, t_us_start
        self.samples_per_pass = max(1, int(round(session.duration * self.rate_hz)))
        self._rng = np.random.default_rng(seed)
        self._next = 0

    def next_block(self) -> _Block:
        """Return the next _BLOCK samples (beyond the session's end unless looping)."""
        k = np.arange(self._next, self._next + _BLOCK, dtype=np.int64)
        self._next += _BLOCK
        noise = self._rng.standard_normal((_BLOCK, 6))
        j = k % self.samples_per_pass if self.loop else k
        kin = self.session.kinematics(j / self.rate_hz)
        a_y, a_z = self.session.specific_force(kin)
        model, zero = self.model, np.zeros(_BLOCK)
        accel = np.column_stack((zero, a_y, a_z)) * model.accel_scale
        accel += np.asarray(model.accel_offset_counts, dtype=float)
        accel += noise[:, 0:3] * (model.accel_noise_std(self.rate_hz) * model.accel_scale)
        gyro = np.column_stack((kin.rate, zero, zero)) * model.gyro_scale
        gyro += np.asarray(model.gyro_bias_counts, dtype=float)
        gyro += noise[:, 3:6] * (model.gyro_noise_std(self.rate_hz) * model.gyro_scale)
        t_us = self.t_us_start + np.rint(k * 1e6 / self.rate_hz).astype(np.int64)
        return _Block(
            t=k / self.rate_hz, truth=kin.theta, rate=kin.rate,
            counts=_clip_int16(np.hstack((accel, gyro))),
            seq=((self.seq_start + k) % SEQ_MODULUS).astype(np.uint16),
            t_us=(t_us % T_US_MODULUS).astype(np.uint32))


@dataclass(frozen=True)
class SimRecording:
    """
    A simulated run: sample times t (s), true angle (rad) and rate (rad/s), raw counts.

    ``counts`` is (N, 6) int16 in ax ay az gx gy gz order; ``seq`` and ``t_us`` are what the
    board's binary frames carry (uint16, uint32 device micros()).
    """

    t: np.ndarray
    truth: np.ndarray
    rate: np.ndarray
    counts: np.ndarray
    seq: np.ndarray
    t_us: np.ndarray
    model: SensorModel
    rate_hz: float

    def __len__(self) -> int:
        """Return the number of samples."""
        return len(self.t)

    @property
    def gyro(self) -> np.ndarray:
        """Return the gyro reading (N, 3) in rad/s, scaled from the counts."""
        return self.counts[:, 3:6].astype(float) / self.model.gyro_scale

    @property
    def accel(self) -> np.ndarray:
        """Return the accelerometer reading (N, 3) in m/s², scaled from the counts."""
        return self.counts[:, 0:3].astype(float) / self.model.accel_scale

    def raw_sample(self, k: int) -> RawSample:
        """Return sample k as the board would send it."""
        return _raw_sample(self.counts[k], self.model.temperature_raw, self.seq[k], self.t_us[k])


def _raw_sample(counts: np.ndarray, temp: int, seq: int, t_us: int) -> RawSample:
    ax, ay, az, gx, gy, gz = (int(c) for c in counts)
    return RawSample(accel=(ax, ay, az), gyro=(gx, gy, gz), temp=temp, seq=int(seq),
                     t_us=int(t_us))


def simulate(session: Session, rate_hz: float, model: SensorModel = SensorModel(),
             seed: int = 0, *, seq_start: int = 0, t_us_start: int = 0) -> SimRecording:
    """
    Simulate one pass of ``session`` sampled at rate_hz (Hz), t = k/rate_hz for t < end.

    ``seed`` fixes the noise; ``seq_start`` and ``t_us_start`` set the device's sequence
    number and micros() at the first sample (to exercise their wrap-around).
    """
    source = _BlockSource(session, rate_hz, model, seed, False, seq_start, t_us_start)
    n = source.samples_per_pass
    blocks = [source.next_block() for _ in range(-(-n // _BLOCK))]

    def joined(field: str) -> np.ndarray:
        return np.concatenate([getattr(block, field) for block in blocks])[:n]

    return SimRecording(t=joined('t'), truth=joined('truth'), rate=joined('rate'),
                        counts=joined('counts'), seq=joined('seq'), t_us=joined('t_us'),
                        model=model, rate_hz=source.rate_hz)


class SimulatedMinSeg:
    """
    Produce the samples of simulate() one at a time, for a live stand-in board.

    With ``loop`` the session starts over after each pass while t, seq and t_us run on
    (the noise keeps coming from the same generator); without it the iteration ends after
    one pass. The first pass is identical to simulate() with the same arguments.
    """

    def __init__(self, session: Session, rate_hz: float, model: SensorModel = SensorModel(),
                 seed: int = 0, *, loop: bool = False, seq_start: int = 0,
                 t_us_start: int = 0) -> None:
        self.session, self.model = session, model
        self._source = _BlockSource(session, rate_hz, model, seed, loop, seq_start, t_us_start)
        self._block: _Block | None = None
        self._position = 0
        self.index = 0  # samples produced so far

    @property
    def rate_hz(self) -> float:
        """Return the sample rate (Hz)."""
        return self._source.rate_hz

    @property
    def samples_per_pass(self) -> int:
        """Return the number of samples in one pass of the session."""
        return self._source.samples_per_pass

    @property
    def finished(self) -> bool:
        """Return True once a non-looping session has produced all its samples."""
        return not self._source.loop and self.index >= self.samples_per_pass

    def next_sample(self) -> tuple[float, float, RawSample]:
        """
        Return (t s, true angle rad, RawSample) of the next sample.

        Raises StopIteration when a non-looping session has ended.
        """
        if self.finished:
            raise StopIteration
        if self._block is None or self._position == _BLOCK:
            self._block, self._position = self._source.next_block(), 0
        block, i = self._block, self._position
        self._position += 1
        self.index += 1
        sample = _raw_sample(block.counts[i], self.model.temperature_raw, block.seq[i],
                             block.t_us[i])
        return float(block.t[i]), float(block.truth[i]), sample

    def __iter__(self) -> Iterator[tuple[float, float, RawSample]]:
        """Return self: iterating yields next_sample() until the session ends."""
        return self

    def __next__(self) -> tuple[float, float, RawSample]:
        """Return next_sample()."""
        return self.next_sample()
