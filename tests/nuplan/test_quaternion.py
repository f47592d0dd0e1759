import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tofg_data.nuplan.quaternion import quaternion_from_yaw, wrap_angle, yaw_from_quaternion

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
half_open_yaw = st.floats(min_value=-math.pi, max_value=math.pi, exclude_max=True)
component = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


def _pyquaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    """What the devkit computes: pyquaternion normalises, then yaw_pitch_roll[0]."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return math.atan2(2 * (w * z - x * y), 1 - 2 * (y * y + z * z))


def test_known_headings():
    assert yaw_from_quaternion(1.0, 0.0, 0.0, 0.0) == 0.0
    h = math.sqrt(0.5)
    assert math.isclose(yaw_from_quaternion(h, 0.0, 0.0, h), math.pi / 2, rel_tol=1e-15)
    assert math.isclose(yaw_from_quaternion(h, 0.0, 0.0, -h), -math.pi / 2, rel_tol=1e-15)
    # a half turn is -pi, not +pi: the range is half-open
    assert yaw_from_quaternion(0.0, 0.0, 0.0, 1.0) == -math.pi
    assert yaw_from_quaternion(0.0, 0.0, 0.0, -1.0) == -math.pi


def test_vectorised_shapes():
    yaw = np.array([[0.0, 0.5], [-1.0, 3.0]])
    q = quaternion_from_yaw(yaw)
    assert all(c.shape == (2, 2) for c in q)
    np.testing.assert_array_equal(q[1], 0.0)
    np.testing.assert_array_equal(q[2], 0.0)
    np.testing.assert_allclose(yaw_from_quaternion(*q), yaw, atol=1e-15)


def test_wrap_angle_values():
    np.testing.assert_array_equal(wrap_angle([0.0, math.pi, -math.pi, 0.25]), [0.0, -math.pi, -math.pi, 0.25])
    np.testing.assert_allclose(
        wrap_angle([3 * math.pi / 2, -3 * math.pi / 2, 4 * math.pi]), [-math.pi / 2, math.pi / 2, 0.0], atol=1e-12
    )


@given(half_open_yaw)
def test_round_trip_in_range(yaw):
    back = float(yaw_from_quaternion(*quaternion_from_yaw(yaw)))
    assert -math.pi <= back < math.pi
    # equal modulo 2 pi (yaw just below pi may come back as -pi)
    assert abs(math.remainder(back - yaw, 2 * math.pi)) < 1e-12


@given(finite)
def test_round_trip_wraps(yaw):
    back = float(yaw_from_quaternion(*quaternion_from_yaw(yaw)))
    assert -math.pi <= back < math.pi
    assert abs(math.remainder(back - float(wrap_angle(yaw)), 2 * math.pi)) < 1e-9


@given(finite)
def test_wrap_angle_range_and_equivalence(angle):
    w = float(wrap_angle(angle))
    assert -math.pi <= w < math.pi
    assert abs(math.remainder(w - angle, 2 * math.pi)) < 1e-9


@given(component, component, component, component, st.floats(min_value=1e-3, max_value=1e3))
def test_matches_devkit_and_ignores_scale(w, x, y, z, scale):
    n2 = w * w + x * x + y * y + z * z
    if n2 < 1e-6 or math.hypot(2 * (w * z - x * y), w * w + x * x - y * y - z * z) < 1e-6 * n2:
        return  # zero quaternion, or pitch at +-90 degrees where yaw is undefined
    expected = _pyquaternion_yaw(w, x, y, z)
    got = float(yaw_from_quaternion(w, x, y, z))
    assert abs(math.remainder(got - expected, 2 * math.pi)) < 1e-9
    scaled = float(yaw_from_quaternion(w * scale, x * scale, y * scale, z * scale))
    assert abs(math.remainder(scaled - got, 2 * math.pi)) < 1e-9
