"""Facts both sides share, the ground station and the simulator: ArduCopter's
mode numbers and angle wrapping. One copy each; everything else imports them.
"""

from __future__ import annotations

import math

# ArduCopter custom_mode numbers (ArduCopter/mode.h, Mode::Number): what the
# vehicle layer asks for and what the simulated flight controller reports.
COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
    "RTL": 6, "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
    "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}
MODE_NAMES: dict[int, str] = {v: k for k, v in COPTER_MODES.items()}

_TWO_PI = 2 * math.pi
_HALF_PI = math.pi / 2


def wrap_pi(a):
    """An angle in [-pi, pi) (a float or a numpy array)."""
    return (a + math.pi) % _TWO_PI - math.pi


def wrap_half_pi(a):
    """An angle modulo pi, in [-pi/2, pi/2) (a float or a numpy array)."""
    return (a + _HALF_PI) % math.pi - _HALF_PI
