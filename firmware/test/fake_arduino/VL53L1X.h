#pragma once
#include <stdint.h>
/* The parts of Pololu's VL53L1X class the sender uses. */
class VL53L1X {
  public:
    enum DistanceMode { Short, Medium, Long, Unknown };
    enum RangeStatus : uint8_t {
        RangeValid = 0, SigmaFail = 1, SignalFail = 2, RangeValidMinRangeClipped = 3, OutOfBoundsFail = 4,
        MinRangeFail = 13, None = 255
    };
    struct RangingData {
        uint16_t range_mm;
        RangeStatus range_status;
        float peak_signal_count_rate_MCPS;
        float ambient_count_rate_MCPS;
    };
    RangingData ranging_data;
    uint8_t last_status;
    void setAddress(uint8_t new_addr);
    bool init(bool io_2v8 = true);
    bool setDistanceMode(DistanceMode mode);
    bool setMeasurementTimingBudget(uint32_t budget_us);
    void startContinuous(uint32_t period_ms);
    uint16_t read(bool blocking = true);
    bool dataReady();
    void setTimeout(uint16_t timeout);
};
