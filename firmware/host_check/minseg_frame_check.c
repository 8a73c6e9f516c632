/*
 * Host-side check of the firmware's frame encoder and its MPU-6050 low-pass filter choice.
 *
 * Compiles minseg_frame.h and mpu6050_config.h, exactly as the sketch includes them, with the
 * machine's C compiler, so test/test_firmware.py can hold their output against the Python
 * parser and the protocol's test vector.
 *
 *   minseg_frame_check counts     stdin: "seq t_us ax ay az temp gx gy gz" per line
 *   minseg_frame_check registers  stdin: "seq t_us" and the 14 register bytes in hex per line
 *   minseg_frame_check crc        stdin: raw bytes
 *   minseg_frame_check rates      no input
 *
 * counts and registers print one frame per input line as 25 hex bytes; crc prints 0xXXXX;
 * rates prints "rate_hz dlpf_cfg accel_bw_hz gyro_bw_hz" for every rate from 25 to 1000 Hz.
 * A malformed or out-of-range input line is an error (exit status 2).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "minseg_frame.h"
#include "mpu6050_config.h"

#define LINE_LENGTH 256
#define MAX_FIELDS 16

static void fail(const char *what, unsigned long line_number)
{
    fprintf(stderr, "minseg_frame_check: line %lu: %s\n", line_number, what);
    exit(2);
}

/* Split line into whitespace-separated integers of the given base; return how many. */
static int parse_integers(char *line, int base, long long values[MAX_FIELDS])
{
    int count = 0;
    char *token = strtok(line, " \t\r\n");
    while (token != NULL) {
        char *end = NULL;
        if (count == MAX_FIELDS) {
            return -1;
        }
        values[count] = strtoll(token, &end, base);
        if (*end != '\0') {
            return -1;
        }
        ++count;
        token = strtok(NULL, " \t\r\n");
    }
    return count;
}

static int in_range(long long value, long long low, long long high)
{
    return value >= low && value <= high;
}

static void print_frame(const uint8_t frame[MINSEG_FRAME_SIZE])
{
    unsigned i;
    for (i = 0; i < MINSEG_FRAME_SIZE; ++i) {
        printf(i == 0 ? "%02x" : " %02x", frame[i]);
    }
    printf("\n");
}

/* Encode one frame per input line, from counts or from the 14 register bytes. */
static int encode_lines(int from_registers)
{
    char line[LINE_LENGTH];
    unsigned long line_number = 0;
    while (fgets(line, sizeof line, stdin) != NULL) {
        long long values[MAX_FIELDS];
        int16_t counts[MINSEG_COUNT_FIELDS];
        uint8_t frame[MINSEG_FRAME_SIZE];
        unsigned i;
        char *seq_end = NULL;
        char *t_us_end = NULL;
        long long seq = strtoll(line, &seq_end, 10);
        long long t_us = strtoll(seq_end, &t_us_end, 10);
        ++line_number;
        if (seq_end == line || t_us_end == seq_end) {
            fail("expected seq and t_us first", line_number);
        }
        if (!in_range(seq, 0, 0xFFFF) || !in_range(t_us, 0, 0xFFFFFFFFLL)) {
            fail("seq or t_us out of range", line_number);
        }
        if (from_registers) {
            uint8_t registers[MINSEG_REGISTER_BYTES];
            if (parse_integers(t_us_end, 16, values) != (int)MINSEG_REGISTER_BYTES) {
                fail("expected 14 register bytes in hex", line_number);
            }
            for (i = 0; i < MINSEG_REGISTER_BYTES; ++i) {
                if (!in_range(values[i], 0, 0xFF)) {
                    fail("register byte out of range", line_number);
                }
                registers[i] = (uint8_t)values[i];
            }
            minseg_counts_from_registers(registers, counts);
        } else {
            if (parse_integers(t_us_end, 10, values) != (int)MINSEG_COUNT_FIELDS) {
                fail("expected 7 counts: ax ay az temp gx gy gz", line_number);
            }
            for (i = 0; i < MINSEG_COUNT_FIELDS; ++i) {
                if (!in_range(values[i], INT16_MIN, INT16_MAX)) {
                    fail("count out of int16 range", line_number);
                }
                counts[i] = (int16_t)values[i];
            }
        }
        minseg_frame_encode(frame, (uint16_t)seq, (uint32_t)t_us, counts);
        print_frame(frame);
    }
    return 0;
}

static int print_crc(void)
{
    static uint8_t data[1u << 16];
    size_t length = fread(data, 1, sizeof data, stdin);
    if (length == sizeof data && fgetc(stdin) != EOF) {
        fail("crc takes at most 65536 bytes", 1);
    }
    printf("0x%04X\n", minseg_crc16_ccitt_false(data, length));
    return 0;
}

static int print_rates(void)
{
    uint16_t rate;
    for (rate = 25; rate <= 1000; ++rate) {
        uint8_t cfg = mpu6050_dlpf_for_rate(rate);
        printf("%u %u %u %u\n", rate, cfg, mpu6050_accel_bandwidth_hz(cfg),
               mpu6050_gyro_bandwidth_hz(cfg));
    }
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 2 && strcmp(argv[1], "counts") == 0) {
        return encode_lines(0);
    }
    if (argc == 2 && strcmp(argv[1], "registers") == 0) {
        return encode_lines(1);
    }
    if (argc == 2 && strcmp(argv[1], "crc") == 0) {
        return print_crc();
    }
    if (argc == 2 && strcmp(argv[1], "rates") == 0) {
        return print_rates();
    }
    fprintf(stderr, "usage: minseg_frame_check counts|registers|crc|rates\n");
    return 2;
}
