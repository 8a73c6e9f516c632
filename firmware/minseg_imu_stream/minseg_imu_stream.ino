/*
 * minseg_imu_stream: stream the MinSeg's MPU-6050 raw counts as binary frame v1.
 *
 * Board: Arduino Mega 2560 (the MinSeg), also builds for an Uno (ATmega328P).
 * Wire format: shared/reference/serial-protocol.md, section 1 (minseg_frame.h encodes it).
 *
 * Every 1/RATE_HZ s, on a schedule kept by micros(), the sketch reads the 14 data bytes at
 * ACCEL_XOUT_H in one I2C burst and sends them with a sequence number, the micros() of the
 * read and a CRC. Full scales are the driver's defaults (+-250 deg/s, +-4 g); the sensor
 * samples at 1 kHz behind the widest digital low-pass filter that lies below the Nyquist
 * frequency RATE_HZ / 2, so each read gets a sample at most 1 ms old. Raw counts only:
 * scaling is the driver's job.
 *
 * Status goes out as text lines starting with '#', which the driver logs. While the
 * MPU-6050 is missing or answers with the wrong WHO_AM_I, the sketch says so once a second
 * and keeps retrying; it never streams made-up samples.
 *
 * Settings: edit the defaults below, or pass -DRATE_HZ=... -DBAUD=... to the compiler
 * (arduino-cli: --build-property "compiler.cpp.extra_flags=-DRATE_HZ=1000 -DBAUD=500000").
 */
#include <Wire.h>

#include "minseg_frame.h"
#include "mpu6050_config.h"

#ifndef RATE_HZ
#define RATE_HZ 100  // frames per second, 25 (the lab's Ts = 0.04 s) .. 1000
#endif
#ifndef BAUD
#define BAUD 250000  // exact on a 16 MHz board, as are 500000 and 1000000
#endif
#ifndef MPU6050_ADDRESS
#define MPU6050_ADDRESS 0x68  // AD0 low; 0x69 with AD0 high
#endif

#if RATE_HZ < 25 || RATE_HZ > 1000
#error "RATE_HZ must lie in 25..1000"
#endif
#if BAUD > F_CPU / 8
#error "BAUD is above what the UART can do at this clock (F_CPU / 8)"
#endif

// HardwareSerial runs the UART at F_CPU / (8 (UBRR + 1)): at 16 MHz 115200 becomes 117647
// and 230400 becomes 222222, while 250000, 500000 and 1000000 are exact. A frame is 25 bytes
// of 10 bits (8N1), so the line must carry RATE_HZ * 250 bit/s.
// (57600 on a 16 MHz board is set up without U2X, as the USB bridge's firmware does too.)
#if F_CPU == 16000000L && BAUD == 57600
#define UART_ACTUAL_BAUD (F_CPU / (16 * ((F_CPU / 8 / BAUD - 1) / 2 + 1)))
#else
#define UART_ACTUAL_BAUD (F_CPU / (8 * ((F_CPU / 4 / BAUD - 1) / 2 + 1)))
#endif
#if RATE_HZ * 250L > UART_ACTUAL_BAUD
#error "BAUD cannot carry RATE_HZ frames per second: each frame is 250 bits on 8N1"
#endif

const uint32_t kPeriodUs = 1000000UL / RATE_HZ;
const uint32_t kI2cClockHz = 400000UL;    // fast mode: a 14-byte burst takes about 0.4 ms
const uint32_t kI2cTimeoutUs = 2000UL;    // a stuck bus is reset instead of hanging the loop
const unsigned long kRetryMs = 1000UL;    // between attempts to find the MPU-6050
const uint8_t kMaxReadFailures = 3;       // failed bursts in a row before re-initialising
const unsigned long kResetSettleMs = 100; // DEVICE_RESET completes within 100 ms
const unsigned long kGyroStartupMs = 50;  // gyro start-up time is 30 ms (datasheet 6.1)

bool streaming = false;
unsigned long lastAttemptMs = 0;
uint32_t nextSampleUs = 0;
uint16_t seq = 0;
uint8_t readFailures = 0;

void printHexByte(uint8_t value)
{
  Serial.print(F("0x"));
  if (value < 0x10) {
    Serial.print('0');
  }
  Serial.print(value, HEX);
}

bool writeRegister(uint8_t reg, uint8_t value)
{
  Wire.beginTransmission((uint8_t)MPU6050_ADDRESS);
  Wire.write(reg);
  Wire.write(value);
  return Wire.endTransmission() == 0;
}

// Read count consecutive registers from first on, with a repeated start between the two.
bool readRegisters(uint8_t first, uint8_t *out, uint8_t count)
{
  Wire.beginTransmission((uint8_t)MPU6050_ADDRESS);
  Wire.write(first);
  if (Wire.endTransmission(false) != 0) {
    return false;
  }
  if (Wire.requestFrom((uint8_t)MPU6050_ADDRESS, count, (uint8_t)true) != count) {
    return false;
  }
  for (uint8_t i = 0; i < count; ++i) {
    out[i] = (uint8_t)Wire.read();
  }
  return true;
}

void reportMissingSensor(bool answered, uint8_t whoAmI)
{
  Serial.print(F("# MPU-6050 "));
  if (answered) {
    Serial.print(F("WHO_AM_I is "));
    printHexByte(whoAmI);
    Serial.print(F(", expected "));
    printHexByte(MPU6050_WHO_AM_I_VALUE);
  } else {
    Serial.print(F("not answering"));
  }
  Serial.print(F(" at I2C address "));
  printHexByte(MPU6050_ADDRESS);
  Serial.print(F("; retrying in 1 s\n"));
}

void reportReady(uint8_t dlpfCfg)
{
  Serial.print(F("# MPU-6050 ready: +-250 deg/s, +-4 g, DLPF_CFG "));
  Serial.print(dlpfCfg);
  Serial.print(F(" (accel "));
  Serial.print(mpu6050_accel_bandwidth_hz(dlpfCfg));
  Serial.print(F(" Hz, gyro "));
  Serial.print(mpu6050_gyro_bandwidth_hz(dlpfCfg));
  Serial.print(F(" Hz), sampled at "));
  Serial.print(MPU6050_FILTERED_OUTPUT_HZ);
  Serial.print(F(" Hz\n"));
}

// Check WHO_AM_I, reset and configure the MPU-6050; return true once it took every setting.
// The waits here block, but only while nothing is being streamed.
bool startSensor()
{
  uint8_t whoAmI = 0;
  bool answered = readRegisters(MPU6050_REG_WHO_AM_I, &whoAmI, 1);
  if (!answered || whoAmI != MPU6050_WHO_AM_I_VALUE) {
    reportMissingSensor(answered, whoAmI);
    return false;
  }
  const uint8_t dlpfCfg = mpu6050_dlpf_for_rate(RATE_HZ);
  bool configured = writeRegister(MPU6050_REG_PWR_MGMT_1, MPU6050_PWR_DEVICE_RESET);
  delay(kResetSettleMs);
  configured = configured
               && writeRegister(MPU6050_REG_PWR_MGMT_1, MPU6050_PWR_CLOCK_PLL_GYRO_X)
               && writeRegister(MPU6050_REG_SMPLRT_DIV, MPU6050_SMPLRT_DIV_1_KHZ)
               && writeRegister(MPU6050_REG_CONFIG, dlpfCfg)
               && writeRegister(MPU6050_REG_GYRO_CONFIG, MPU6050_GYRO_FS_250_DPS)
               && writeRegister(MPU6050_REG_ACCEL_CONFIG, MPU6050_ACCEL_FS_4_G);
  if (!configured) {
    Serial.print(F("# MPU-6050 did not accept its configuration; retrying in 1 s\n"));
    return false;
  }
  delay(kGyroStartupMs);
  reportReady(dlpfCfg);
  return true;
}

// Read one sample, stamped with the micros() of the read, and send it as frame v1.
void sendSample()
{
  uint8_t registers[MINSEG_REGISTER_BYTES];
  int16_t counts[MINSEG_COUNT_FIELDS];
  uint8_t frame[MINSEG_FRAME_SIZE];
  const uint32_t tUs = micros();
  const bool read = readRegisters(MPU6050_REG_ACCEL_XOUT_H, registers, sizeof registers);
  const uint16_t slot = seq++;
  if (!read) {
    if (++readFailures >= kMaxReadFailures) {
      Serial.print(F("# MPU-6050 stopped answering; re-initialising\n"));
      streaming = false;
      lastAttemptMs = millis();
    }
    return;
  }
  readFailures = 0;
  minseg_counts_from_registers(registers, counts);
  minseg_frame_encode(frame, slot, tUs, counts);
  Serial.write(frame, sizeof frame);
}

void tryToStart()
{
  lastAttemptMs = millis();
  streaming = startSensor();
  if (streaming) {
    readFailures = 0;
    nextSampleUs = micros();
  }
}

void setup()
{
  Serial.begin(BAUD);
  Wire.begin();
  Wire.setClock(kI2cClockHz);
  Wire.setWireTimeout(kI2cTimeoutUs, true);
  Serial.print(F("# minseg_imu_stream: binary frame v1, "));
  Serial.print(RATE_HZ);
  Serial.print(F(" Hz, "));
  Serial.print((uint32_t)BAUD);
  Serial.print(F(" baud\n"));
  tryToStart();
}

void loop()
{
  if (!streaming) {
    if (millis() - lastAttemptMs >= kRetryMs) {
      tryToStart();
    }
    return;
  }
  const uint32_t now = micros();
  if ((int32_t)(now - nextSampleUs) < 0) {
    return;
  }
  // Slots missed while the loop was held up are skipped; seq counts them, so the driver
  // sees the gap instead of a burst of late samples.
  const uint32_t late = now - nextSampleUs;
  if (late >= kPeriodUs) {
    const uint32_t missed = late / kPeriodUs;
    seq += (uint16_t)missed;
    nextSampleUs += missed * kPeriodUs;
  }
  nextSampleUs += kPeriodUs;
  sendSample();
}
