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

CXX ?= c++
FAKE := -Itest/fake_arduino -Icommon
HAVE_CXX := $(shell command -v $(CXX) >/dev/null 2>&1 && echo yes)

.PHONY: test check-hal parse-stdin clean

# The C parser as a stdin filter, which the Python tests compare with theirs.
parse-stdin: $(BUILD)/parse_stdin
$(BUILD)/parse_stdin: test/parse_stdin.c common/dronesem_frame.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(WARN) -Icommon -o $@ test/parse_stdin.c

test: $(BUILD)/test_firmware check-hal
	ASAN_OPTIONS=detect_leaks=0 ./$(BUILD)/test_firmware $(VECTORS)

# The hardware layers and sketches, compiled (not linked) against declarations of
# the Arduino-ESP32 core and Pololu's ToF classes: both ToF models, both ESP-NOW
# callback signatures. Catches a broken sketch without an ESP32 toolchain.
check-hal:
ifeq ($(HAVE_CXX),yes)
	for def in "-DTOF_MODEL_VL53L1X=0 -DFAKE_IDF_MINOR=5" "-DTOF_MODEL_VL53L1X=1 -DFAKE_IDF_MINOR=1"; do \
	  $(CXX) -std=gnu++17 -fsyntax-only -Wall -Wextra -Werror $(FAKE) -Iesp32_sender $$def esp32_sender/hal_esp32.cpp && \
	  $(CXX) -std=gnu++17 -fsyntax-only -Wall -Wextra -Werror $(FAKE) -Iesp32_receiver $$def esp32_receiver/hal_esp32.cpp \
	  || exit 1; done
	$(CXX) -std=gnu++17 -fsyntax-only -Wall -Werror $(FAKE) -Iesp32_sender -include Arduino.h -x c++ esp32_sender/esp32_sender.ino
	$(CXX) -std=gnu++17 -fsyntax-only -Wall -Werror $(FAKE) -Iesp32_receiver -include Arduino.h -x c++ esp32_receiver/esp32_receiver.ino
	$(CXX) -std=gnu++17 -fsyntax-only -Wall -Werror -Icommon -x c++ esp32_sender/sender_logic.c esp32_receiver/receiver_logic.c
else
	@echo "check-hal: no C++ compiler ($(CXX)); skipped"
endif

$(BUILD)/test_firmware: $(SRCS) $(HDRS)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(WARN) $(SAN) -Icommon -o $@ $(SRCS) -lm

clean:
	rm -rf $(BUILD)
