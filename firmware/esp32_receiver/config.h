/* Receiver settings: change these to match your set-up. */
#ifndef RECEIVER_CONFIG_H
#define RECEIVER_CONFIG_H

/* USB serial to the laptop; must match sensors.baud in configs/default.yaml. */
#define USB_BAUD 921600

/* The sender's station MAC (printed by esp32_sender at boot). All 0xFF:
 * broadcast, which works without pairing but gets no ESP-NOW acknowledgements. */
#define SENDER_MAC {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF}
#define ESPNOW_CHANNEL 1

#endif
