"""Monitors, the per-tick plausibility checks (coopbeam_rt/monitors.py), on hand-made frames:
each check fires on its fault, names the joint, and stays quiet on a healthy rig (sensor noise,
fast but possible motion, a joint held gently with a frozen reading)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopbeam_rt.monitors import Monitors
from hal.frame import SensorFrame

DT = 1e-3
Q0 = np.array([[1.5, -1.55, 0.25], [3.25, -1.2, 1.3]])
CODE = 10.0 / 2**15 * (2 * math.pi / 4.0)  # one 16-bit code of a +-10 V AI in rad (Hall: 4 V per 2 pi)
HARD, GENTLE = [[0.5, 0.0, 0.0], [0.0, 0.0, -0.5]], [[0.1, 0.1, 0.1], [0.1, 0.1, 0.1]]


def frame(q=Q0, deflection=0.0, **flags) -> SensorFrame:
    f = SensorFrame(q=np.array(q, dtype=float), deflection=deflection)
    for name, value in flags.items():
        if name == "hall_fault":
            f.hall_fault[value] = True
        elif name == "limit":
            f.limits[value] = True
        else:
            setattr(f, name, value)
    f.any_fault = bool(f.hall_fault.any() or f.limits.any() or f.strain_saturated)
    return f


def tick(m: Monitors, q, duty) -> str | None:
    """The daemon's order: the frame's checks, then (after control) the stuck check."""
    return m.sensors(frame(q)) or m.stuck(duty)


# --- jumps -----------------------------------------------------------------------------------

@pytest.mark.parametrize("arm, joint", [(0, 0), (1, 2)])
def test_a_jump_beyond_the_possible_step_faults_naming_the_joint(arm, joint):
    m = Monitors(DT)
    assert m.sensors(frame()) is None
    q = Q0.copy()
    q[arm, joint] += 1.2 * m.max_step
    reason = m.sensors(frame(q))
    assert reason is not None and f"arm {arm + 1} joint {joint + 1} jumped" in reason


def test_a_healthy_sensor_with_noise_at_full_speed_does_not_fault():
    """1.5 mrad rms of noise (about twice the rig's 0.8), quantised, on joints moving at the
    motors' 4.3 rad/s no-load speed for 2000 ticks: never a jump."""
    rng = np.random.default_rng(1)
    m = Monitors(DT)
    for k in range(2000):
        q = Q0 + 4.3 * k * DT + rng.normal(0.0, 1.5e-3, (2, 3))
        assert m.sensors(frame(np.round(q / CODE) * CODE)) is None, k


def test_reset_forgets_the_last_reading():
    m = Monitors(DT)
    m.sensors(frame())
    m.reset()
    assert m.sensors(frame(Q0 + 1.0)) is None


# --- non-finite values -----------------------------------------------------------------------

@pytest.mark.parametrize("where, value", [("q", math.nan), ("q", math.inf), ("q", -math.inf),
                                          ("deflection", math.nan), ("deflection", math.inf)])
def test_a_non_finite_sensor_value_faults(where, value):
    m = Monitors(DT)
    assert m.sensors(frame()) is None
    q, deflection = Q0.copy(), 0.0
    if where == "q":
        q[1, 1] = value
    else:
        deflection = value
    assert m.sensors(frame(q, deflection)) == "non-finite sensor value"


def test_large_finite_values_are_not_non_finite():
    m = Monitors(DT)
    assert m.sensors(frame(Q0 * 0 + 1e300, 1e300)) is None  # the sum overflows; no term is inf


# --- the HAL's flags -------------------------------------------------------------------------

@pytest.mark.parametrize("flags, reason", [
    ({"hall_fault": (1, 2)}, "Hall sensor arm 2 joint 3 in its diagnostic zone (open wire or supply)"),
    ({"limit": (0, 1, 1)}, "limit max of arm 1 joint 2 tripped"),
    ({"limit": (1, 0, 0)}, "limit min of arm 2 joint 1 tripped"),
    ({"strain_saturated": True}, "strain amplifier saturated (deflection over range)"),
])
def test_each_flag_faults_with_its_reason(flags, reason):
    m = Monitors(DT)
    assert m.sensors(frame()) is None
    assert m.sensors(frame(**flags)) == reason


def test_no_flags_no_fault():
    m = Monitors(DT)
    for _ in range(3):
        assert m.sensors(frame(estop=False)) is None


# --- stuck sensors ---------------------------------------------------------------------------

@pytest.mark.parametrize("duty, name", [(HARD, "arm 1 joint 1"),
                                        ([[0.0, 0.0, 0.0], [0.0, 0.0, -0.5]], "arm 2 joint 3")])
def test_a_frozen_reading_on_a_joint_driven_hard_faults_after_stuck_ticks(duty, name):
    m = Monitors(DT)
    n = m.stuck_ticks
    # the first read has nothing to compare with; each later identical read counts one tick
    for k in range(n):
        assert tick(m, Q0, duty) is None, k
    reason = tick(m, Q0, duty)
    assert reason is not None and f"Hall sensor {name} stuck" in reason


def test_a_frozen_reading_on_a_joint_commanded_gently_does_not_fault():
    """Holding still with a small duty (below stuck_duty) is what a healthy joint does."""
    m = Monitors(DT)
    assert m.stuck_duty > 0.1
    for k in range(10 * m.stuck_ticks):
        assert tick(m, Q0, GENTLE) is None, k


def test_a_healthy_noisy_sensor_on_a_joint_driven_hard_does_not_fault():
    """0.8 mrad rms (the rig's Hall noise) over 0.5 mrad ADC codes: the reading repeats now
    and then, never for stuck_ticks in a row."""
    rng = np.random.default_rng(2)
    m = Monitors(DT)
    for k in range(10 * m.stuck_ticks):
        q = np.round((Q0 + rng.normal(0.0, 8e-4, (2, 3))) / CODE) * CODE
        assert tick(m, q, [[0.9] * 3, [-0.9] * 3]) is None, k


def test_the_stuck_count_restarts_when_the_duty_drops_or_the_reading_moves():
    m = Monitors(DT)
    n = m.stuck_ticks
    for _ in range(n):  # one short of the fault
        assert tick(m, Q0, HARD) is None
    assert tick(m, Q0, GENTLE) is None  # a gentle tick: the count restarts
    for _ in range(n - 1):
        assert tick(m, Q0, HARD) is None
    assert tick(m, Q0 + CODE, HARD) is None  # one code of change: restarts again
    for _ in range(n - 1):
        assert tick(m, Q0 + CODE, HARD) is None
    assert tick(m, Q0 + CODE, HARD) is not None  # n identical reads after the change


# --- the control path ------------------------------------------------------------------------

def test_control_checks():
    m = Monitors(DT, weight_norm_limit=20.0)
    ok_tau, ok_duty = [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]], [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]
    assert m.control(ok_tau, ok_duty, [1.0, 19.9]) is None
    assert m.control([[0.1, math.nan, 0.3], [0.1, 0.2, 0.3]], ok_duty, [1.0, 1.0]) == \
        "non-finite value in the control path"
    assert m.control(ok_tau, [[0.1, 0.2, 0.3], [math.inf, 0.2, 0.3]], [1.0, 1.0]) == \
        "non-finite value in the control path"
    assert m.control([[1e308, 1e308, 0.0], [0.0] * 3], ok_duty, [1.0, 1.0]) is None  # overflowing sum only
    assert "FATAC 2 weight norm 20.1 above its bound 20" in m.control(ok_tau, ok_duty, [1.0, 20.1])
    assert "FATAC 1 weight norm nan" in m.control(ok_tau, ok_duty, [math.nan, 1.0])
    assert Monitors(DT).control(ok_tau, ok_duty, [1e9, 1e9]) is None  # no bound configured
