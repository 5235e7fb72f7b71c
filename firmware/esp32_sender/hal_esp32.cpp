// The sender's hardware layer on the ESP32 (Arduino core 3.x). Only this file
// touches the hardware; the logic in sender_logic.c is tested on the host.
#include <Arduino.h>
#include <WiFi.h>
#include <Wire.h>
#include <esp_idf_version.h>
#include <esp_now.h>
#include <esp_wifi.h>

#include "config.h"
#include "sender_hal.h"
#include "sender_hw.h"

#if TOF_MODEL_VL53L1X
#include <VL53L1X.h>
static VL53L1X tof[DF_TOF_COUNT];
#else
#include <VL53L0X.h>
static VL53L0X tof[DF_TOF_COUNT];
#endif

static const uint8_t XSHUT[DF_TOF_COUNT] = {PIN_XSHUT_FRONT, PIN_XSHUT_BACK, PIN_XSHUT_RIGHT,
                                            PIN_XSHUT_LEFT, PIN_XSHUT_UP, PIN_XSHUT_DOWN};
static uint16_t last_mm[DF_TOF_COUNT];
static const uint8_t PEER[6] = RECEIVER_MAC;
static HardwareSerial &FC = Serial2;
static portMUX_TYPE mux = portMUX_INITIALIZER_UNLOCKED;
static sender_t *g_s;

static void on_recv_cb(const esp_now_recv_info_t *info, const uint8_t *data, int len) {
    (void)info;
    if (g_s && len > 0) sender_on_espnow_recv(g_s, data, (size_t)len);
}

#if ESP_IDF_VERSION >= ESP_IDF_VERSION_VAL(5, 5, 0)
static void on_sent_cb(const wifi_tx_info_t *info, esp_now_send_status_t status) { (void)info; (void)status; }
#else
static void on_sent_cb(const uint8_t *mac, esp_now_send_status_t status) { (void)mac; (void)status; }
#endif

void sender_hw_begin(sender_t *s) {
    g_s = s;
    Serial.begin(DEBUG_BAUD);
    Wire.begin(PIN_I2C_SDA, PIN_I2C_SCL, I2C_HZ);
    FC.setRxBufferSize(1024);
    FC.begin(FC_BAUD, SERIAL_8N1, PIN_FC_RX, PIN_FC_TX);
    WiFi.mode(WIFI_STA);
    WiFi.disconnect();
    esp_wifi_set_channel(ESPNOW_CHANNEL, WIFI_SECOND_CHAN_NONE);
    if (esp_now_init() != ESP_OK) {
        Serial.println("esp_now_init failed; restarting");
        delay(1000);
        ESP.restart();
    }
    esp_now_register_recv_cb(on_recv_cb);
    esp_now_register_send_cb(on_sent_cb);
    esp_now_peer_info_t peer = {};
    memcpy(peer.peer_addr, PEER, 6);
    peer.channel = ESPNOW_CHANNEL;
    peer.encrypt = false;
    esp_now_add_peer(&peer);
    Serial.printf("dronesem sender, MAC %s\n", WiFi.macAddress().c_str());
}

void sender_hw_debug(const sender_t *s, uint32_t now) {
    static uint32_t next = 0;
    if ((int32_t)(now - next) < 0) return;
    next = now + DEBUG_PERIOD_MS;
    Serial.printf("seq %lu sent %lu fail %lu missed %lu imu_err %lu mav %lu/%lu to_fc_drop %lu from_fc_drop %lu tof_ok %d%d%d%d%d%d\n",
                  (unsigned long)s->seq, (unsigned long)s->samples_sent, (unsigned long)s->sample_send_fail,
                  (unsigned long)s->missed_slots, (unsigned long)s->imu_errors, (unsigned long)s->mav_packets_sent,
                  (unsigned long)s->mav_send_fail, (unsigned long)s->to_fc.dropped_records,
                  (unsigned long)s->from_fc.dropped_records, s->tof_ok[0], s->tof_ok[1], s->tof_ok[2],
                  s->tof_ok[3], s->tof_ok[4], s->tof_ok[5]);
}

extern "C" {

uint32_t shal_millis(void) { return millis(); }
void shal_delay_ms(uint32_t ms) { delay(ms); }

void shal_xshut_write(int sensor, int level) {
    pinMode(XSHUT[sensor], OUTPUT);
    digitalWrite(XSHUT[sensor], level ? HIGH : LOW);
}

int shal_tof_begin(int sensor, uint8_t address) {
    tof[sensor].setTimeout(TOF_TIMEOUT_MS);
    if (!tof[sensor].init()) return 0;
    tof[sensor].setAddress(address);
#if TOF_MODEL_VL53L1X
    tof[sensor].setDistanceMode(VL53L1X::Long);
    tof[sensor].setMeasurementTimingBudget(TOF_TIMING_BUDGET_US);
    tof[sensor].startContinuous(TOF_TIMING_BUDGET_US / 1000);
#else
    tof[sensor].setMeasurementTimingBudget(TOF_TIMING_BUDGET_US);
    tof[sensor].startContinuous();
#endif
    last_mm[sensor] = DF_TOF_NO_READING;
    return 1;
}

uint16_t shal_tof_read_mm(int sensor) {
    // Non-blocking: take a reading only when the sensor has one, else resend the last.
#if TOF_MODEL_VL53L1X
    if (tof[sensor].dataReady()) {
        uint16_t mm = tof[sensor].read(false);
        // A target below the minimum range is sent as 0 ("too close"), never as out of range.
        last_mm[sensor] = sender_tof_vl53l1x(mm, (uint8_t)tof[sensor].ranging_data.range_status);
    }
#else
    if (tof[sensor].readReg(VL53L0X::RESULT_INTERRUPT_STATUS) & 0x07) {
        // Passed on raw: 8190/8191 when nothing is in range (the host: unknown), a value
        // below 30 mm when something is closer than the minimum range (the host: too close).
        last_mm[sensor] = tof[sensor].readReg16Bit(VL53L0X::RESULT_RANGE_STATUS + 10);
        tof[sensor].writeReg(VL53L0X::SYSTEM_INTERRUPT_CLEAR, 0x01);
    }
    if (tof[sensor].last_status != 0) last_mm[sensor] = DF_TOF_NO_READING;  // I2C error
#endif
    return last_mm[sensor];
}

static bool mpu_write(uint8_t reg, uint8_t v) {
    Wire.beginTransmission(MPU6050_ADDR);
    Wire.write(reg);
    Wire.write(v);
    return Wire.endTransmission() == 0;
}

int shal_imu_begin(void) {
    Wire.beginTransmission(MPU6050_ADDR);
    Wire.write(0x75);  // WHO_AM_I
    if (Wire.endTransmission(false) != 0 || Wire.requestFrom(MPU6050_ADDR, 1) != 1) return 0;
    if (Wire.read() != 0x68) return 0;
    return mpu_write(0x6B, 0x00)      // wake, internal clock
           && mpu_write(0x1A, 0x03)   // DLPF 44 Hz
           && mpu_write(0x1B, 0x08)   // gyro +-500 dps
           && mpu_write(0x1C, 0x08);  // accel +-4 g
}

int shal_imu_read_raw(int16_t raw[7]) {
    Wire.beginTransmission(MPU6050_ADDR);
    Wire.write(0x3B);
    if (Wire.endTransmission(false) != 0) return 0;
    if (Wire.requestFrom(MPU6050_ADDR, 14) != 14) return 0;
    for (int i = 0; i < 7; i++) {
        uint8_t hi = Wire.read(), lo = Wire.read();
        raw[i] = (int16_t)((hi << 8) | lo);
    }
    return 1;
}

int shal_espnow_send(const uint8_t *data, size_t len) { return esp_now_send(PEER, data, len) == ESP_OK; }

size_t shal_fc_read(uint8_t *dst, size_t max) {
    size_t k = (size_t)FC.available();
    if (k > max) k = max;
    return k ? FC.readBytes(dst, k) : 0;
}

size_t shal_fc_write(const uint8_t *src, size_t n) {
    size_t room = (size_t)FC.availableForWrite();
    if (n > room) n = room;
    return n ? FC.write(src, n) : 0;
}

void shal_lock(void) { portENTER_CRITICAL(&mux); }
void shal_unlock(void) { portEXIT_CRITICAL(&mux); }

}  // extern "C"
