"""The safety contract's figures (design brief, "Safety contract"), in one place.

Parameters may lower these, never raise them (`shared.config.bounded`): a refused value
names the parameter and the figure it may not pass. docs/safety.md says what each one
guards against.
"""

from __future__ import annotations

JOYSTICK_TIMEOUT_S = 0.15  # the arbiter commands zero on an older joystick
PERCEPTION_TIMEOUT_S = 0.20  # ... or on older layers (assisted modes)
COMMAND_TIMEOUT_S = 0.15  # the motor driver (and the chair's controller) stops following
FUTURE_TOLERANCE_S = 0.05  # a stamp further ahead than this is not trusted (clock skew)
MAX_STEP_S = 0.1  # the longest time one motor update may accelerate over (a stalled loop)
MIN_LOOP_HZ = 20.0  # the motor driver's watchdog acts at least this often (50 ms)
# The hardest watchdog stop a deployment may choose (`watchdog_decel`, docs/safety.md):
# 2.5 g, beyond which the person is thrown out of the seat.
MAX_EMERGENCY_DECEL = 24.5  # m/s^2

__all__ = [
    "COMMAND_TIMEOUT_S",
    "FUTURE_TOLERANCE_S",
    "JOYSTICK_TIMEOUT_S",
    "MAX_EMERGENCY_DECEL",
    "MAX_STEP_S",
    "MIN_LOOP_HZ",
    "PERCEPTION_TIMEOUT_S",
]
