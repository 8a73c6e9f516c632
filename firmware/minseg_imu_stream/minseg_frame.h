/*
 * Binary frame v1 of the MinSeg IMU stream (shared/reference/serial-protocol.md, section 1).
 *
 * 25 bytes, all multi-byte fields little-endian:
 *   0  sync 0xA5 0x5A
 *   2  version 0x01
 *   3  seq   uint16, +1 per sample slot, wraps 65535 -> 0
 *   5  t_us  uint32, device micros() at the register read, wraps every ~71.6 min
 *   9  ax ay az temp gx gy gz, int16 x 7, MPU-6050 register order
 *   23 crc   uint16, CRC-16/CCITT-FALSE over bytes 2..22
 *
 * Plain C99 that is also valid C++ and needs nothing from Arduino, so the sketch and the
 * host-side check (firmware/host_check) compile this very code.
 */
#ifndef MINSEG_FRAME_H
#define MINSEG_FRAME_H

#include <stddef.h>
#include <stdint.h>

#define MINSEG_FRAME_SIZE 25u
#define MINSEG_FRAME_SYNC0 0xA5u
#define MINSEG_FRAME_SYNC1 0x5Au
#define MINSEG_FRAME_VERSION 1u
#define MINSEG_FRAME_CRC_FIRST 2u   /* first byte the CRC covers */
#define MINSEG_FRAME_CRC_OFFSET 23u /* where the CRC goes; it covers bytes 2..22 */
#define MINSEG_COUNT_FIELDS 7u      /* ax ay az temp gx gy gz */
#define MINSEG_REGISTER_BYTES 14u   /* ACCEL_XOUT_H (0x3B) .. GYRO_ZOUT_L (0x48) */
#define MINSEG_CRC16_INIT 0xFFFFu

/* Advance a CRC-16/CCITT-FALSE (poly 0x1021, no reflection) by one byte, without a table. */
static inline uint16_t minseg_crc16_update(uint16_t crc, uint8_t byte)
{
    uint8_t x = (uint8_t)((crc >> 8) ^ byte);
    x = (uint8_t)(x ^ (x >> 4));
    return (uint16_t)((uint16_t)(crc << 8) ^ (uint16_t)((uint16_t)x << 12)
                      ^ (uint16_t)((uint16_t)x << 5) ^ x);
}

/* Return CRC-16/CCITT-FALSE (init 0xFFFF, no final xor) of length bytes; "123456789" -> 0x29B1. */
static inline uint16_t minseg_crc16_ccitt_false(const uint8_t *data, size_t length)
{
    uint16_t crc = MINSEG_CRC16_INIT;
    size_t i;
    for (i = 0; i < length; ++i) {
        crc = minseg_crc16_update(crc, data[i]);
    }
    return crc;
}

static inline void minseg_put_u16le(uint8_t *out, uint16_t value)
{
    out[0] = (uint8_t)(value & 0xFFu);
    out[1] = (uint8_t)(value >> 8);
}

static inline void minseg_put_u32le(uint8_t *out, uint32_t value)
{
    minseg_put_u16le(out, (uint16_t)(value & 0xFFFFu));
    minseg_put_u16le(out + 2, (uint16_t)(value >> 16));
}

/* Return the int16 that a big-endian MPU-6050 register pair holds (two's complement). */
static inline int16_t minseg_int16_from_be(uint8_t high, uint8_t low)
{
    uint16_t raw = (uint16_t)(((uint16_t)high << 8) | low);
    return raw < 0x8000u ? (int16_t)raw : (int16_t)((int32_t)raw - 65536L);
}

/* Split the 14-byte burst read at 0x3B into ax ay az temp gx gy gz raw counts. */
static inline void minseg_counts_from_registers(
    const uint8_t registers[MINSEG_REGISTER_BYTES], int16_t counts[MINSEG_COUNT_FIELDS])
{
    uint8_t i;
    for (i = 0; i < MINSEG_COUNT_FIELDS; ++i) {
        counts[i] = minseg_int16_from_be(registers[2 * i], registers[2 * i + 1]);
    }
}

/* Write one frame v1 into frame[0..24]: sync, version, seq, t_us, the 7 counts, CRC. */
static inline void minseg_frame_encode(
    uint8_t frame[MINSEG_FRAME_SIZE], uint16_t seq, uint32_t t_us,
    const int16_t counts[MINSEG_COUNT_FIELDS])
{
    uint8_t i;
    frame[0] = MINSEG_FRAME_SYNC0;
    frame[1] = MINSEG_FRAME_SYNC1;
    frame[2] = MINSEG_FRAME_VERSION;
    minseg_put_u16le(frame + 3, seq);
    minseg_put_u32le(frame + 5, t_us);
    for (i = 0; i < MINSEG_COUNT_FIELDS; ++i) {
        minseg_put_u16le(frame + 9 + 2 * i, (uint16_t)counts[i]);
    }
    minseg_put_u16le(
        frame + MINSEG_FRAME_CRC_OFFSET,
        minseg_crc16_ccitt_false(
            frame + MINSEG_FRAME_CRC_FIRST, MINSEG_FRAME_CRC_OFFSET - MINSEG_FRAME_CRC_FIRST));
}

#endif /* MINSEG_FRAME_H */
