"""PWM on a USB-6211 counter: what duty the hardware can generate, and when to stop instead.

Each pulse must be at least two ticks of the 80 MHz timebase high and low, so a counter cannot
output duty 0 or 1 (DAQmx refuses with -200077 at creation and -200684 on a write). A PWM input
that must read "off" (the MD10C brakes on PWM low; a sign-magnitude MDDS10 stops at magnitude 0)
is produced by *stopping* the counter task, whose output then idles low.
"""

from __future__ import annotations

TIMEBASE_HZ = 80e6
MIN_TICKS = 2


def duty_limits(frequency_hz: float) -> tuple[float, float]:
    """The smallest and largest duty a counter generates at this frequency."""
    period_ticks = round(TIMEBASE_HZ / frequency_hz)
    d = MIN_TICKS / period_ticks
    return d, 1.0 - d


class PwmPlan:
    """What to write to one counter at its frequency: a duty it can generate, or stop it (its
    duty limits computed once: this runs every tick)."""

    __slots__ = ("lo", "hi")

    def __init__(self, frequency_hz: float) -> None:
        self.lo, self.hi = duty_limits(frequency_hz)

    def __call__(self, duty: float) -> float | None:
        """The duty to write, or None for "stop the counter (idle low)"."""
        if not duty >= self.lo:  # also NaN
            return None
        return self.hi if duty > self.hi else duty

