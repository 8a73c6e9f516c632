/*
 * MPU-6050 registers the sketch writes, and the choice of digital low-pass filter for a
 * frame rate (MPU-6000/6050 Register Map rev 4.2, sections 4.2-4.6).
 *
 * Plain C99 that is also valid C++, compiled into the sketch and into the host-side check.
 */
#ifndef MPU6050_CONFIG_H
#define MPU6050_CONFIG_H

#include <stdint.h>

#define MPU6050_REG_SMPLRT_DIV 0x19u
#define MPU6050_REG_CONFIG 0x1Au       /* DLPF_CFG in bits 2:0 */
#define MPU6050_REG_GYRO_CONFIG 0x1Bu  /* FS_SEL in bits 4:3 */
#define MPU6050_REG_ACCEL_CONFIG 0x1Cu /* AFS_SEL in bits 4:3 */
#define MPU6050_REG_ACCEL_XOUT_H 0x3Bu /* first of the 14 data bytes */
#define MPU6050_REG_PWR_MGMT_1 0x6Bu
#define MPU6050_REG_WHO_AM_I 0x75u

#define MPU6050_WHO_AM_I_VALUE 0x68u
#define MPU6050_PWR_DEVICE_RESET 0x80u
#define MPU6050_PWR_CLOCK_PLL_GYRO_X 0x01u /* SLEEP cleared, CLKSEL = 1 */
#define MPU6050_GYRO_FS_250_DPS 0x00u      /* FS_SEL = 0: +-250 deg/s, 131 counts per deg/s */
#define MPU6050_ACCEL_FS_4_G 0x08u         /* AFS_SEL = 1: +-4 g, 8192 counts per g */

/*
 * With the DLPF on (DLPF_CFG 1..6) the sample rate is 1 kHz / (1 + SMPLRT_DIV). The sketch
 * keeps it at 1 kHz whatever RATE_HZ is: the DLPF does the anti-aliasing, and a read then
 * never gets a sample older than 1 ms nor the same sample twice (RATE_HZ <= 500), whereas a
 * divider matched to RATE_HZ would let the two free-running clocks beat and hand out
 * samples up to a whole frame period old.
 */
#define MPU6050_FILTERED_OUTPUT_HZ 1000u
#define MPU6050_SMPLRT_DIV_1_KHZ 0x00u
#define MPU6050_DLPF_CFG_MIN 1u
#define MPU6050_DLPF_CFG_MAX 6u

/* Return the accelerometer -3 dB bandwidth in Hz of DLPF_CFG 0..6 (Register Map table 4.3). */
static inline uint16_t mpu6050_accel_bandwidth_hz(uint8_t dlpf_cfg)
{
    switch (dlpf_cfg) {
    case 0u: return 260u;
    case 1u: return 184u;
    case 2u: return 94u;
    case 3u: return 44u;
    case 4u: return 21u;
    case 5u: return 10u;
    case 6u: return 5u;
    default: return 0u;
    }
}

/* Return the gyro -3 dB bandwidth in Hz of DLPF_CFG 0..6 (Register Map table 4.3). */
static inline uint16_t mpu6050_gyro_bandwidth_hz(uint8_t dlpf_cfg)
{
    switch (dlpf_cfg) {
    case 0u: return 256u;
    case 1u: return 188u;
    case 2u: return 98u;
    case 3u: return 42u;
    case 4u: return 20u;
    case 5u: return 10u;
    case 6u: return 5u;
    default: return 0u;
    }
}

/*
 * Return the DLPF_CFG with the widest bandwidth that still lies below the Nyquist frequency
 * rate_hz / 2 for both sensors, among the settings that give the 1 kHz output rate (1..6).
 */
static inline uint8_t mpu6050_dlpf_for_rate(uint16_t rate_hz)
{
    uint8_t cfg;
    for (cfg = MPU6050_DLPF_CFG_MIN; cfg < MPU6050_DLPF_CFG_MAX; ++cfg) {
        uint16_t widest = mpu6050_accel_bandwidth_hz(cfg) > mpu6050_gyro_bandwidth_hz(cfg)
                              ? mpu6050_accel_bandwidth_hz(cfg)
                              : mpu6050_gyro_bandwidth_hz(cfg);
        if (2u * (uint32_t)widest <= rate_hz) {
            return cfg;
        }
    }
    return MPU6050_DLPF_CFG_MAX;
}

#endif /* MPU6050_CONFIG_H */
