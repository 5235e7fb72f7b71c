/* Sender wiring and settings: change these to match your PCB. */
#ifndef SENDER_CONFIG_H
#define SENDER_CONFIG_H

/* 0: VL53L0X (Pololu VL53L0X library), 1: VL53L1X (Pololu VL53L1X library). */
#ifndef TOF_MODEL_VL53L1X
#define TOF_MODEL_VL53L1X 0
#endif

#define PIN_I2C_SDA 21
#define PIN_I2C_SCL 22
#define I2C_HZ 400000

/* XSHUT of each ToF, in the order front, back, right, left, up, down. */
#define PIN_XSHUT_FRONT 32
#define PIN_XSHUT_BACK 33
#define PIN_XSHUT_RIGHT 25
#define PIN_XSHUT_LEFT 26
#define PIN_XSHUT_UP 27
#define PIN_XSHUT_DOWN 14
#define TOF_TIMEOUT_MS 30
#define TOF_TIMING_BUDGET_US 20000 /* the VL53L0X minimum: about 50 new readings a second */

#define MPU6050_ADDR 0x68 /* AD0 low */

/* Flight controller TELEM port on UART2. */
#define PIN_FC_RX 16
#define PIN_FC_TX 17
#define FC_BAUD 57600

/* The receiver's station MAC (printed by esp32_receiver at boot). All 0xFF:
 * broadcast, which works without pairing but gets no ESP-NOW acknowledgements. */
#define RECEIVER_MAC {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF}
#define ESPNOW_CHANNEL 1

#define DEBUG_BAUD 115200
#define DEBUG_PERIOD_MS 5000

#endif
