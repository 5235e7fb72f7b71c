// The receiver's hardware layer on the ESP32 (Arduino core 3.x). Only this file
// touches the hardware; the logic in receiver_logic.c is tested on the host.
// USB serial carries frames only: nothing else may be printed on it.
#include <Arduino.h>
#include <WiFi.h>
#include <esp_idf_version.h>
#include <esp_now.h>
#include <esp_wifi.h>

#include "config.h"
#include "receiver_hal.h"
#include "receiver_hw.h"

static const uint8_t PEER[6] = SENDER_MAC;
static portMUX_TYPE mux = portMUX_INITIALIZER_UNLOCKED;
static receiver_t *g_r;

static void on_recv_cb(const esp_now_recv_info_t *info, const uint8_t *data, int len) {
    int8_t rssi = (info && info->rx_ctrl) ? (int8_t)info->rx_ctrl->rssi : (int8_t)-127;
    if (g_r && len > 0) receiver_on_espnow_recv(g_r, data, (size_t)len, rssi);
}

#if ESP_IDF_VERSION >= ESP_IDF_VERSION_VAL(5, 5, 0)
static void on_sent_cb(const wifi_tx_info_t *info, esp_now_send_status_t status) {
    (void)info;
    if (g_r) receiver_on_send_done(g_r, status == ESP_NOW_SEND_SUCCESS);
}
#else
static void on_sent_cb(const uint8_t *mac, esp_now_send_status_t status) {
    (void)mac;
    if (g_r) receiver_on_send_done(g_r, status == ESP_NOW_SEND_SUCCESS);
}
#endif

void receiver_hw_begin(receiver_t *r) {
    g_r = r;
    Serial.setRxBufferSize(2048);
    Serial.setTxBufferSize(4096);
    Serial.begin(USB_BAUD);
    WiFi.mode(WIFI_STA);
    WiFi.disconnect();
    esp_wifi_set_channel(ESPNOW_CHANNEL, WIFI_SECOND_CHAN_NONE);
    if (esp_now_init() != ESP_OK) {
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
}

extern "C" {

uint32_t rhal_millis(void) { return millis(); }

size_t rhal_usb_read(uint8_t *dst, size_t max) {
    size_t k = (size_t)Serial.available();
    if (k > max) k = max;
    return k ? Serial.readBytes(dst, k) : 0;
}

size_t rhal_usb_write(const uint8_t *src, size_t n) {
    size_t room = (size_t)Serial.availableForWrite();
    if (n > room) n = room;
    return n ? Serial.write(src, n) : 0;
}

int rhal_espnow_send(const uint8_t *data, size_t len) { return esp_now_send(PEER, data, len) == ESP_OK; }

void rhal_lock(void) { portENTER_CRITICAL(&mux); }
void rhal_unlock(void) { portEXIT_CRITICAL(&mux); }

}  // extern "C"
