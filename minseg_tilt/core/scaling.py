"""
MPU-6050 raw counts to SI units (REP 103: rad/s, m/s²).

The MPU-6050 maps its full scale to 32768 counts (lab Preparation 7): ±250 °/s
gives 131.072 counts per °/s, ±4 g gives 8192 counts per g.
"""

import math

COUNTS_PER_FULL_SCALE = 32768
STANDARD_GRAVITY = 9.80665  # m/s² per g
GYRO_FULL_SCALES_DPS = (250, 500, 1000, 2000)
ACCEL_FULL_SCALES_G = (2, 4, 8, 16)
INT16_MIN = -32768
INT16_MAX = 32767
# A rate within half a count of the int16 limit is a clipped one (lab Task 7).
SATURATION_FRACTION = (INT16_MAX - 0.5) / COUNTS_PER_FULL_SCALE


def gyro_counts_per_rad_s(full_scale_dps: int) -> float:
    """Return gyro counts per rad/s for a full scale of ±full_scale_dps °/s."""
    if full_scale_dps not in GYRO_FULL_SCALES_DPS:
        raise ValueError(
            f'gyro full scale must be one of {GYRO_FULL_SCALES_DPS} deg/s, got {full_scale_dps}')
    return COUNTS_PER_FULL_SCALE / math.radians(full_scale_dps)


def accel_counts_per_m_s2(full_scale_g: int) -> float:
    """Return accelerometer counts per m/s² for a full scale of ±full_scale_g g."""
    if full_scale_g not in ACCEL_FULL_SCALES_G:
        raise ValueError(
            f'accelerometer full scale must be one of {ACCEL_FULL_SCALES_G} g, got {full_scale_g}')
    return COUNTS_PER_FULL_SCALE / (full_scale_g * STANDARD_GRAVITY)


def temperature_celsius(raw: int) -> float:
    """Return the die temperature in °C from the raw TEMP_OUT register."""
    return raw / 340.0 + 36.53
