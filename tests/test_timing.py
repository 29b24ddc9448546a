"""The time law: chord / centripetal spacing, exact peaks, the uniform time scale."""

import math

import numpy as np
import pytest

from motionctl import so3
from motionctl.config import Limits
from motionctl.errors import PlanningError
from motionctl.spline import FrameSpline
from motionctl.timing import check_limits, scale_factor, spacing, violation_message, SCALE_MARGIN

LIM = Limits(max_speed=0.5, max_acceleration=2.0, max_angular_speed=1.0, max_angular_acceleration=4.0)


def test_chord_spacing_combines_translation_and_rotation():
    P = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0, 0], [0.5, 0.4, 0]], dtype=float)
    rv = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0.6], [0, 0, 0.7]], dtype=float)
    R = so3.rotvec_to_matrix(rv)
    t = spacing(P, R, LIM)
    # translation only: 0.2 m / 0.5 m/s; rotation only: 0.6 rad / 1 rad/s; both: the slower
    assert np.allclose(np.diff(t), [0.4, 0.6, max(0.5 / 0.5, 0.1 / 1.0)])
    assert t[0] == 0.0
    tc = spacing(P, R, LIM, centripetal=True)
    assert np.allclose(np.diff(tc), np.sqrt(np.diff(t)))


def test_zero_length_gap_is_named():
    P = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]], dtype=float)
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    with pytest.raises(PlanningError, match=r"waypoints\[1\] and waypoints\[2\] are the same pose"):
        spacing(P, R, LIM)


def line(k, L=0.3, T=2.0, turn=0.0):
    """Two poses L apart (and ``turn`` rad about z), rest to rest in T seconds."""
    P = np.array([[0, 0, 0], [L, 0, 0]], dtype=float)
    R = so3.rotvec_to_matrix(np.array([[0, 0, 0], [0, 0, turn]], dtype=float))
    return FrameSpline.interpolate([0.0, T], P, R, k)


@pytest.mark.parametrize("k", [3, 5])
def test_peaks_are_exact_for_a_straight_line(k):
    """The two-pose spline is p0 + L h(t/T): h = 3s^2 - 2s^3 (k=3), 10s^3 - 15s^4 + 6s^5 (k=5).

    Peak speed 1.5 L/T and 1.875 L/T at mid-way; peak acceleration 6 L/T^2 (at the ends, k=3)
    and 10/sqrt(3) L/T^2 at s = 1/2 -+ sqrt(3)/6 (k=5): between dense samples, found by the
    local refinement.
    """
    L, T = 0.3, 2.0
    chk = check_limits(line(k, L, T), LIM)
    v, a = (1.5, 6.0) if k == 3 else (1.875, 10 / math.sqrt(3))
    assert math.isclose(chk["max_speed"].peak, v * L / T, rel_tol=1e-9)
    assert math.isclose(chk["max_acceleration"].peak, a * L / T ** 2, rel_tol=1e-6)
    assert math.isclose(chk["max_speed"].t, T / 2, abs_tol=1e-6)
    if k == 5:
        assert math.isclose(chk["max_acceleration"].t, T * (0.5 - math.sqrt(3) / 6), abs_tol=1e-3) or \
            math.isclose(chk["max_acceleration"].t, T * (0.5 + math.sqrt(3) / 6), abs_tol=1e-3)
    assert chk["max_angular_speed"].peak < 1e-12


def test_angular_peaks_for_a_pure_turn():
    th, T = 1.2, 3.0
    spl = FrameSpline.interpolate([0.0, T], np.zeros((2, 3)),
                                  so3.rotvec_to_matrix(np.array([[0, 0, 0], [0, 0, th]], float)), 5)
    # B blends R0 and R1 linearly, so the projected angle is atan2(h sin th, 1 - h + h cos th):
    # check the peak against a brute-force dense finite difference of that closed form
    s = np.linspace(0, 1, 200001)
    h = s ** 3 * (10 - 15 * s + 6 * s * s)
    ang = np.arctan2(h * math.sin(th), 1 - h + h * math.cos(th))
    w = np.gradient(ang, s * T)
    chk = check_limits(spl, LIM)
    assert math.isclose(chk["max_angular_speed"].peak, w.max(), rel_tol=1e-6)
    assert chk["max_speed"].peak < 1e-12


def test_scale_factor_meets_every_limit_with_the_binding_one_at_equality():
    spl = line(5, L=0.4, T=1.0, turn=0.8)
    chk = check_limits(spl, LIM)
    s = scale_factor(chk)
    assert s > 1.0
    after = check_limits(spl.scaled(s), LIM)
    ratios = [p.ratio for p in after.peaks]
    assert max(ratios) <= 1.0
    assert max(ratios) >= 1.0 - 2 * SCALE_MARGIN
    assert after.binding.name == chk.binding.name
    # and the other way round: a slow motion is sped up to its limits
    fast = scale_factor(check_limits(line(5, L=0.01, T=10.0), LIM))
    assert fast < 0.1


def test_violation_message_says_which_where_how_much():
    chk = check_limits(line(5, L=0.4, T=0.5), LIM)
    msg = violation_message(chk, lambda t: "between waypoints[0] and waypoints[1]")
    assert "max_speed" in msg and "max_acceleration" in msg
    assert "between waypoints[0] and waypoints[1]" in msg and "at t = " in msg
    v = chk["max_speed"]
    assert f"by {100 * (v.ratio - 1):.1f}%" in msg
    assert f"stretch the times by {chk.scale:.4g}x" in msg and "--fit-limits" in msg
