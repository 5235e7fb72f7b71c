# Host tests of the firmware logic with the system C compiler: the shared frame
# header, the sender and receiver logic against fake hardware (test/fake_hal.c),
# checked against the test vectors that the Python tests read too.
CC ?= cc
CFLAGS ?= -O1 -g
WARN := -std=c99 -Wall -Wextra -Werror -Wshadow
BUILD := build
VECTORS := ../tests/vectors/serial_frames.json
# Sanitizers when the compiler has them (leak checking off: the JSON reader keeps its tree).
SAN := $(shell echo 'int main(void){return 0;}' | $(CC) -x c -fsanitize=address,undefined -o /dev/null - 2>/dev/null \
	&& echo -fsanitize=address,undefined -fno-sanitize-recover=undefined)
SRCS := test/test_firmware.c test/fake_hal.c esp32_sender/sender_logic.c esp32_receiver/receiver_logic.c
HDRS := $(wildcard common/*.h esp32_sender/*.h esp32_receiver/*.h test/*.h)

.PHONY: test clean

test: $(BUILD)/test_firmware
	ASAN_OPTIONS=detect_leaks=0 ./$(BUILD)/test_firmware $(VECTORS)

$(BUILD)/test_firmware: $(SRCS) $(HDRS)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(WARN) $(SAN) -Icommon -o $@ $(SRCS) -lm

clean:
	rm -rf $(BUILD)
