"""The serial link to the ESP32 receiver: frame codec, the paper's text lines,
and the ``sensors`` process that bridges the link and the bus (docs/architecture.md §7)."""
