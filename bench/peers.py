"""
Published orientation filters as tilt estimators: VQF, Fusion (imufusion), ahrs.

Each peer gets its documented defaults and the recording's sample times (VQF and ahrs'
complementary filter take one fixed period: the median spacing), and its orientation
quaternion (sensor to earth, Hamilton, w first, earth z up) is turned into the tilt about the
sensor's x axis, atan2(u_y, u_z) of the up vector u expressed in the sensor frame.
"""

import math

from datasets import nominal_period
import numpy as np


def up_vector(quat: np.ndarray) -> np.ndarray:
    """
    Return the earth's up direction in the sensor frame for sensor-to-earth quaternions.

    quat is (N, 4) w, x, y, z; the result is the third row of the rotation matrix, R^T e_z.
    """
    w, x, y, z = quat.T
    return np.column_stack([2.0 * (x * z - w * y), 2.0 * (y * z + w * x),
                            1.0 - 2.0 * (x * x + y * y)])


def tilt_from_quat(quat: np.ndarray) -> np.ndarray:
    """Return atan2(u_y, u_z) (radians) of the up vector for sensor-to-earth quaternions."""
    u = up_vector(quat)
    return np.arctan2(u[:, 1], u[:, 2])


def sample_periods(t: np.ndarray) -> np.ndarray:
    """Return per-sample dt (s); the first sample gets the nominal period."""
    dt = np.diff(t, prepend=t[0] - nominal_period(t))
    return np.where(dt > 0, dt, nominal_period(t))


def vqf_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run VQF 6D (C++ updateBatch, default parameters) at the nominal period."""
    from vqf import VQF
    out = VQF(nominal_period(t)).updateBatch(np.ascontiguousarray(gyro),
                                             np.ascontiguousarray(accel))
    return tilt_from_quat(out['quat6D'])


def fusion_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run Fusion AHRS (imufusion, default settings) with per-sample dt."""
    import imufusion
    ahrs = imufusion.Ahrs()
    settings = imufusion.AhrsSettings()
    settings.sample_rate = 1.0 / nominal_period(t)
    ahrs.set_settings(settings)
    gyro_dps = np.degrees(gyro)
    accel_g = accel / 9.80665
    quat = np.empty((len(t), 4))
    for i, dt in enumerate(sample_periods(t)):
        ahrs.set_sample_period(float(dt))
        ahrs.update_no_magnetometer(gyro_dps[i], accel_g[i])
        quat[i] = ahrs.get_quaternion()
    return tilt_from_quat(quat)


def _ahrs_loop(filt, gyro: np.ndarray, accel: np.ndarray, dts: np.ndarray,
               q0: np.ndarray) -> np.ndarray:
    quat = np.empty((len(dts), 4))
    quat[0] = q0
    for i in range(1, len(dts)):
        quat[i] = filt.updateIMU(quat[i - 1], gyr=gyro[i], acc=accel[i], dt=float(dts[i]))
    return quat


def madgwick_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run ahrs' Madgwick (default gain) with per-sample dt, started from the first accel."""
    from ahrs.common.orientation import acc2q
    from ahrs.filters import Madgwick
    filt = Madgwick(frequency=1.0 / nominal_period(t))
    return tilt_from_quat(_ahrs_loop(filt, gyro, accel, sample_periods(t), acc2q(accel[0])))


def mahony_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run ahrs' Mahony (default gains) with per-sample dt, started from the first accel."""
    from ahrs.common.orientation import acc2q
    from ahrs.filters import Mahony
    filt = Mahony(frequency=1.0 / nominal_period(t))
    return tilt_from_quat(_ahrs_loop(filt, gyro, accel, sample_periods(t), acc2q(accel[0])))


def ahrs_complementary_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run ahrs' Complementary (default gain) at the nominal period (its batch has fixed Dt)."""
    from ahrs.filters import Complementary
    filt = Complementary(gyr=gyro, acc=accel, frequency=1.0 / nominal_period(t))
    return tilt_from_quat(filt.Q)


PEERS = {
    'vqf': vqf_tilt,
    'fusion': fusion_tilt,
    'madgwick': madgwick_tilt,
    'mahony': mahony_tilt,
    'ahrs_complementary': ahrs_complementary_tilt,
}

STILL_TILT = math.radians(-30.0)  # rad, the sanity check's pose
