/*
 * Run the compiled MinSeg firmware under simavr: an emulated MPU-6050 on the AVR's I2C bus
 * plays back recorded or simulated raw counts, and UART0 is bridged to a pseudo-terminal, so
 * the driver reads frames made by the real firmware binary.
 *
 * usage: minseg_simavr --elf FILE --mcu atmega2560|atmega328p [--samples FILE]
 *                      [--sample-rate HZ] [--duration S] [--realtime]
 *                      [--who-am-i N] [--no-sensor] [--fail-every N]
 *
 *   --samples      little-endian int16 records "ax ay az temp gx gy gz" (register order), the
 *                  sensor output at full scales +-4 g and +-250 deg/s, --sample-rate per
 *                  second (default 1000); the data registers show record floor(t * rate)
 *                  at simulated time t, the last one after the end. Without it they read 0.
 *   --duration     simulated seconds to run (default: until killed)
 *   --realtime     hold simulated time to wall-clock time (for a live driver)
 *   --who-am-i     the WHO_AM_I value the sensor answers with (default 0x68)
 *   --no-sensor    nothing answers on the I2C bus
 *   --fail-every   refuse (NACK) every Nth burst read: the register pointer write of 0x3B
 *
 * stdout: "pty /dev/pts/N" once the terminal is ready, and at the end one line
 * "mpu6050 PWR_MGMT_1=0x.. SMPLRT_DIV=0x.. CONFIG=0x.. GYRO_CONFIG=0x.. ACCEL_CONFIG=0x..
 * bursts=N failed=N sim_s=S wall_s=S" with the sensor's final settings, the number of reads
 * that started at ACCEL_XOUT_H and the number of bursts refused by --fail-every. Bytes the
 * firmware sends are kept until the terminal takes them; bytes written to the terminal are
 * not passed to the firmware.
 *
 * simavr's UART takes 11 bit times per byte (it always counts a parity bit), so the line is
 * 10 % slower than the firmware's 8N1: at 1 kHz, give it 500000 baud rather than 250000.
 */
#define _DEFAULT_SOURCE
#define _XOPEN_SOURCE 700
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_twi.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>
#include <sim_time.h>

#include "../minseg_imu_stream/minseg_frame.h"
#include "../minseg_imu_stream/mpu6050_config.h"

#define F_CPU_HZ 16000000u
#define MPU6050_I2C_ADDRESS 0x68u
#define MPU6050_REGISTERS 128u
#define PWR_MGMT_1_SLEEP 0x40u
#define TABLE_ACCEL_AFS_SEL 1u /* the sample records are at +-4 g ... */
#define TABLE_GYRO_FS_SEL 0u   /* ... and +-250 deg/s */
#define PACE_EVERY_CYCLES 16000u /* 1 ms of AVR time */

enum { MPU_IRQ_FROM_AVR = 0, MPU_IRQ_TO_AVR, MPU_IRQ_COUNT };

typedef struct {
    avr_t *avr;
    avr_irq_t *irq;
    uint8_t registers[MPU6050_REGISTERS];
    uint8_t who_am_i;
    uint8_t pointer;
    int selected;
    int expect_pointer;
    const int16_t *samples;
    size_t sample_count;
    double sample_rate_hz;
    unsigned long bursts;
    unsigned long fail_every;
    unsigned long pointer_writes; /* of ACCEL_XOUT_H, counted for --fail-every */
    unsigned long failed;
} mpu6050_t;

typedef struct {
    int master;
    int slave;
    uint8_t *data;
    size_t length;
    size_t capacity;
    size_t written;
} pty_bridge_t;

static volatile sig_atomic_t stop_requested = 0;

static void on_signal(int signal_number)
{
    (void)signal_number;
    stop_requested = 1;
}

static void die(const char *what)
{
    fprintf(stderr, "minseg_simavr: %s\n", what);
    exit(2);
}

static void mpu6050_reset(mpu6050_t *mpu)
{
    memset(mpu->registers, 0, sizeof mpu->registers);
    mpu->registers[MPU6050_REG_PWR_MGMT_1] = PWR_MGMT_1_SLEEP;
    mpu->registers[MPU6050_REG_WHO_AM_I] = mpu->who_am_i;
}

static int16_t rescale(int16_t counts, int shift)
{
    int32_t value = shift >= 0 ? (int32_t)counts * (1 << shift) : (int32_t)counts >> -shift;
    if (value > INT16_MAX) {
        return INT16_MAX;
    }
    if (value < INT16_MIN) {
        return INT16_MIN;
    }
    return (int16_t)value;
}

/*
 * Copy the record of this instant into ACCEL_XOUT_H..GYRO_ZOUT_L, at the full scales the
 * firmware set (the records are at +-4 g and +-250 deg/s), unless the sensor sleeps.
 */
static void mpu6050_update_data(mpu6050_t *mpu)
{
    int16_t counts[MINSEG_COUNT_FIELDS];
    uint8_t i;
    size_t index;
    int accel_shift = (int)TABLE_ACCEL_AFS_SEL
                      - (int)((mpu->registers[MPU6050_REG_ACCEL_CONFIG] >> 3) & 3u);
    int gyro_shift = (int)TABLE_GYRO_FS_SEL
                     - (int)((mpu->registers[MPU6050_REG_GYRO_CONFIG] >> 3) & 3u);
    if (mpu->registers[MPU6050_REG_PWR_MGMT_1] & PWR_MGMT_1_SLEEP || mpu->sample_count == 0) {
        return;
    }
    index = (size_t)((double)mpu->avr->cycle / F_CPU_HZ * mpu->sample_rate_hz);
    if (index >= mpu->sample_count) {
        index = mpu->sample_count - 1;
    }
    for (i = 0; i < MINSEG_COUNT_FIELDS; ++i) {
        int16_t value = mpu->samples[index * MINSEG_COUNT_FIELDS + i];
        if (i < 3) {
            value = rescale(value, accel_shift);
        } else if (i > 3) {
            value = rescale(value, gyro_shift);
        }
        counts[i] = value;
    }
    for (i = 0; i < MINSEG_COUNT_FIELDS; ++i) {
        uint16_t raw = (uint16_t)counts[i];
        mpu->registers[MPU6050_REG_ACCEL_XOUT_H + 2 * i] = (uint8_t)(raw >> 8);
        mpu->registers[MPU6050_REG_ACCEL_XOUT_H + 2 * i + 1] = (uint8_t)(raw & 0xFFu);
    }
}

static void mpu6050_write(mpu6050_t *mpu, uint8_t reg, uint8_t value)
{
    if (reg == MPU6050_REG_PWR_MGMT_1 && (value & MPU6050_PWR_DEVICE_RESET)) {
        mpu6050_reset(mpu);
    } else if (reg < MPU6050_REG_ACCEL_XOUT_H || (reg > 0x60u && reg != MPU6050_REG_WHO_AM_I)) {
        mpu->registers[reg] = value; /* 0x3B..0x60 (data) and WHO_AM_I are read-only */
    }
}

static void mpu6050_reply(mpu6050_t *mpu, uint8_t msg, uint8_t addr, uint8_t data)
{
    avr_raise_irq(mpu->irq + MPU_IRQ_TO_AVR, avr_twi_irq_msg(msg, addr, data));
}

/* Answer one I2C event from the AVR's TWI master, as the MPU-6050's slave interface does. */
static void mpu6050_on_twi(struct avr_irq_t *irq, uint32_t value, void *param)
{
    mpu6050_t *mpu = (mpu6050_t *)param;
    avr_twi_msg_irq_t event;
    (void)irq;
    event.u.v = value;
    if (event.u.twi.msg & TWI_COND_STOP) {
        mpu->selected = 0;
    }
    if (event.u.twi.msg & TWI_COND_START) {
        mpu->selected = (event.u.twi.addr >> 1) == MPU6050_I2C_ADDRESS;
        if (mpu->selected) {
            /* the data registers refresh while the serial interface is idle */
            mpu6050_update_data(mpu);
            mpu->expect_pointer = !(event.u.twi.addr & 1u);
            if ((event.u.twi.addr & 1u) && mpu->pointer == MPU6050_REG_ACCEL_XOUT_H) {
                ++mpu->bursts;
            }
            mpu6050_reply(mpu, TWI_COND_ACK, event.u.twi.addr, 1);
        }
    }
    if (!mpu->selected) {
        return;
    }
    if (event.u.twi.msg & TWI_COND_WRITE) {
        if (mpu->expect_pointer) {
            mpu->pointer = (uint8_t)(event.u.twi.data & 0x7Fu);
            mpu->expect_pointer = 0;
            if (mpu->pointer == MPU6050_REG_ACCEL_XOUT_H && mpu->fail_every != 0
                && ++mpu->pointer_writes % mpu->fail_every == 0) {
                ++mpu->failed;
                mpu->selected = 0;
                return; /* no ACK: the master sees a NACK on the pointer byte */
            }
        } else {
            mpu6050_write(mpu, mpu->pointer, event.u.twi.data);
            mpu->pointer = (uint8_t)((mpu->pointer + 1u) & 0x7Fu);
        }
        mpu6050_reply(mpu, TWI_COND_ACK, event.u.twi.addr, 1);
    }
    if (event.u.twi.msg & TWI_COND_READ) {
        mpu6050_reply(mpu, TWI_COND_READ, event.u.twi.addr, mpu->registers[mpu->pointer]);
        mpu->pointer = (uint8_t)((mpu->pointer + 1u) & 0x7Fu);
    }
}

static void mpu6050_attach(mpu6050_t *mpu, avr_t *avr)
{
    static const char *names[MPU_IRQ_COUNT] = {"32<mpu6050.in", "8>mpu6050.out"};
    avr_irq_t *twi_out = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT);
    avr_irq_t *twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    if (twi_out == NULL || twi_in == NULL) {
        die("this MCU has no TWI for the MPU-6050");
    }
    mpu->avr = avr;
    mpu->irq = avr_alloc_irq(&avr->irq_pool, 0, MPU_IRQ_COUNT, names);
    avr_irq_register_notify(mpu->irq + MPU_IRQ_FROM_AVR, mpu6050_on_twi, mpu);
    avr_connect_irq(twi_out, mpu->irq + MPU_IRQ_FROM_AVR);
    avr_connect_irq(mpu->irq + MPU_IRQ_TO_AVR, twi_in);
    mpu6050_reset(mpu);
}

static void load_samples(mpu6050_t *mpu, const char *path)
{
    FILE *file = fopen(path, "rb");
    long size;
    size_t i;
    uint8_t *bytes;
    int16_t *samples;
    if (file == NULL || fseek(file, 0, SEEK_END) != 0 || (size = ftell(file)) < 0) {
        die("cannot read the samples file");
    }
    rewind(file);
    if (size == 0 || size % (long)(2 * MINSEG_COUNT_FIELDS) != 0) {
        die("the samples file must hold whole records of 7 int16");
    }
    bytes = malloc((size_t)size);
    samples = malloc((size_t)size);
    if (bytes == NULL || samples == NULL || fread(bytes, 1, (size_t)size, file) != (size_t)size) {
        die("cannot read the samples file");
    }
    fclose(file);
    for (i = 0; i < (size_t)size / 2; ++i) {
        samples[i] = minseg_int16_from_be(bytes[2 * i + 1], bytes[2 * i]);
    }
    free(bytes);
    mpu->samples = samples;
    mpu->sample_count = (size_t)size / (2 * MINSEG_COUNT_FIELDS);
}

static void bridge_on_uart(struct avr_irq_t *irq, uint32_t value, void *param)
{
    pty_bridge_t *bridge = (pty_bridge_t *)param;
    (void)irq;
    if (bridge->length == bridge->capacity) {
        bridge->capacity = bridge->capacity ? 2 * bridge->capacity : 1u << 16;
        bridge->data = realloc(bridge->data, bridge->capacity);
        if (bridge->data == NULL) {
            die("out of memory for the UART buffer");
        }
    }
    bridge->data[bridge->length++] = (uint8_t)value;
}

/* Hand the terminal what it takes now; keep the rest for later. */
static void bridge_flush(pty_bridge_t *bridge)
{
    while (bridge->written < bridge->length) {
        ssize_t n = write(bridge->master, bridge->data + bridge->written,
                          bridge->length - bridge->written);
        if (n <= 0) {
            if (n < 0 && errno != EAGAIN && errno != EINTR) {
                die("writing to the pseudo-terminal failed");
            }
            return;
        }
        bridge->written += (size_t)n;
    }
    bridge->length = bridge->written = 0;
}

static void bridge_open(pty_bridge_t *bridge, avr_t *avr)
{
    struct termios raw;
    uint32_t flags = 0;
    const char *name;
    avr_irq_t *uart_out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    memset(bridge, 0, sizeof *bridge);
    bridge->master = posix_openpt(O_RDWR | O_NOCTTY);
    if (bridge->master < 0 || grantpt(bridge->master) != 0 || unlockpt(bridge->master) != 0
        || (name = ptsname(bridge->master)) == NULL) {
        die("cannot create a pseudo-terminal");
    }
    /* keep the terminal open and raw, so bytes sent before a reader opens it stay intact */
    bridge->slave = open(name, O_RDWR | O_NOCTTY);
    if (bridge->slave < 0 || tcgetattr(bridge->slave, &raw) != 0) {
        die("cannot open the pseudo-terminal");
    }
    cfmakeraw(&raw);
    if (tcsetattr(bridge->slave, TCSANOW, &raw) != 0
        || fcntl(bridge->master, F_SETFL, O_NONBLOCK) != 0) {
        die("cannot set the pseudo-terminal up");
    }
    if (uart_out == NULL) {
        die("this MCU has no UART0");
    }
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(uart_out, bridge_on_uart, bridge);
    printf("pty %s\n", name);
    fflush(stdout);
}

/* Return how many bytes wait in the terminal for its reader. */
static int bytes_unread(const pty_bridge_t *bridge)
{
    int queued = 0;
    return ioctl(bridge->slave, TIOCINQ, &queued) == 0 ? queued : 0;
}

static double wall_seconds(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec + (double)now.tv_nsec * 1e-9;
}

static void sleep_seconds(double seconds)
{
    struct timespec pause;
    pause.tv_sec = (time_t)seconds;
    pause.tv_nsec = (long)((seconds - (double)pause.tv_sec) * 1e9);
    nanosleep(&pause, NULL);
}

int main(int argc, char **argv)
{
    const char *elf = NULL;
    const char *mcu = NULL;
    const char *samples = NULL;
    double sample_rate_hz = 1000.0;
    double duration_s = -1.0;
    int realtime = 0;
    int sensor = 1;
    unsigned long who_am_i = MPU6050_WHO_AM_I_VALUE;
    static elf_firmware_t firmware;
    static mpu6050_t mpu;
    static pty_bridge_t bridge;
    avr_t *avr;
    avr_cycle_count_t next_pace = PACE_EVERY_CYCLES;
    double start;
    int i;

    for (i = 1; i < argc; ++i) {
        int has_value = i + 1 < argc;
        if (strcmp(argv[i], "--elf") == 0 && has_value) {
            elf = argv[++i];
        } else if (strcmp(argv[i], "--mcu") == 0 && has_value) {
            mcu = argv[++i];
        } else if (strcmp(argv[i], "--samples") == 0 && has_value) {
            samples = argv[++i];
        } else if (strcmp(argv[i], "--sample-rate") == 0 && has_value) {
            sample_rate_hz = strtod(argv[++i], NULL);
        } else if (strcmp(argv[i], "--duration") == 0 && has_value) {
            duration_s = strtod(argv[++i], NULL);
        } else if (strcmp(argv[i], "--who-am-i") == 0 && has_value) {
            who_am_i = strtoul(argv[++i], NULL, 0);
        } else if (strcmp(argv[i], "--fail-every") == 0 && has_value) {
            mpu.fail_every = strtoul(argv[++i], NULL, 0);
        } else if (strcmp(argv[i], "--realtime") == 0) {
            realtime = 1;
        } else if (strcmp(argv[i], "--no-sensor") == 0) {
            sensor = 0;
        } else {
            die("usage: minseg_simavr --elf FILE --mcu NAME [--samples FILE] "
                "[--sample-rate HZ] [--duration S] [--realtime] [--who-am-i N] [--no-sensor] "
                "[--fail-every N]");
        }
    }
    if (elf == NULL || mcu == NULL || !(sample_rate_hz > 0.0) || who_am_i > 0xFFu) {
        die("need --elf and --mcu; --sample-rate must be positive, --who-am-i a byte");
    }
    if (elf_read_firmware(elf, &firmware) != 0) {
        die("cannot read the firmware ELF");
    }
    snprintf(firmware.mmcu, sizeof firmware.mmcu, "%s", mcu);
    firmware.frequency = F_CPU_HZ;
    avr = avr_make_mcu_by_name(mcu);
    if (avr == NULL) {
        die("simavr does not know this MCU");
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &firmware);
    avr->frequency = F_CPU_HZ;

    mpu.who_am_i = (uint8_t)who_am_i;
    mpu.sample_rate_hz = sample_rate_hz;
    if (samples != NULL) {
        load_samples(&mpu, samples);
    }
    if (sensor) {
        mpu6050_attach(&mpu, avr);
    }
    bridge_open(&bridge, avr);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);

    start = wall_seconds();
    while (!stop_requested) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "minseg_simavr: the firmware stopped (state %d)\n", state);
            break;
        }
        if (avr->cycle < next_pace) {
            continue;
        }
        next_pace = avr->cycle + PACE_EVERY_CYCLES;
        bridge_flush(&bridge);
        if (duration_s >= 0.0 && (double)avr->cycle >= duration_s * F_CPU_HZ) {
            break;
        }
        if (realtime) {
            double ahead = (double)avr->cycle / F_CPU_HZ - (wall_seconds() - start);
            if (ahead > 0.002) {
                sleep_seconds(ahead);
            }
        }
    }
    /* hand over the rest and let the reader take it before the terminal goes away */
    for (i = 0; i < 300 && (bridge.length > bridge.written || bytes_unread(&bridge) > 0); ++i) {
        bridge_flush(&bridge);
        sleep_seconds(0.01);
    }
    printf("mpu6050 PWR_MGMT_1=0x%02X SMPLRT_DIV=0x%02X CONFIG=0x%02X GYRO_CONFIG=0x%02X "
           "ACCEL_CONFIG=0x%02X bursts=%lu failed=%lu sim_s=%.3f wall_s=%.3f\n",
           mpu.registers[MPU6050_REG_PWR_MGMT_1], mpu.registers[MPU6050_REG_SMPLRT_DIV],
           mpu.registers[MPU6050_REG_CONFIG], mpu.registers[MPU6050_REG_GYRO_CONFIG],
           mpu.registers[MPU6050_REG_ACCEL_CONFIG], mpu.bursts, mpu.failed,
           (double)avr->cycle / F_CPU_HZ, wall_seconds() - start);
    fflush(stdout);
    return 0;
}
