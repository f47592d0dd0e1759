"""savgol_filter against what scipy.signal.savgol_filter (mode "interp") returns: exact on
polynomials, hand-checkable coefficients, scipy's own outputs, its argument errors, linearity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_model.simulation.nuplan_metrics.savgol import savgol_coefficients, savgol_filter

# scipy's docstring example; its last five values are samples of a parabola
SIGNAL = np.array([2, 2, 5, 2, 1, 0, 1, 4, 9], dtype=np.float64)


@pytest.mark.parametrize("window", [3, 5, 7, 21])
def test_a_parabola_and_its_derivatives_are_exact_everywhere(window):
    delta = 0.1
    t = np.arange(21) * delta
    y = 2.0 - 3.0 * t + 0.5 * t**2
    assert savgol_filter(y, window, 2) == pytest.approx(y, abs=1e-12)  # edges included
    assert savgol_filter(y, window, 2, deriv=1, delta=delta) == pytest.approx(-3.0 + t, abs=1e-9)
    assert savgol_filter(y, window, 2, deriv=2, delta=delta) == pytest.approx(np.ones(21), abs=1e-7)
    assert savgol_filter(y, window, 2, deriv=3, delta=delta) == pytest.approx(np.zeros(21))


def test_window_five_order_two_coefficients():
    assert savgol_coefficients(5, 2) == pytest.approx(np.array([-3, 12, 17, 12, -3]) / 35)
    assert savgol_coefficients(5, 2, deriv=1, delta=0.5) == pytest.approx(np.array([-2, -1, 0, 1, 2]) / 10 / 0.5)
    impulse = np.zeros(11)
    impulse[5] = 1.0
    assert savgol_filter(impulse, 5, 2)[3:8] == pytest.approx(np.array([-3, 12, 17, 12, -3]) / 35)


def test_scipy_docstring_example():
    # interior by hand: (-3*2 + 12*2 + 17*5 + 12*2 - 3*1) / 35 = 124/35; the last three are the parabola
    expected = np.array([58, 111, 124, 100, 23, 6, 35, 140, 315]) / 35
    assert savgol_filter(SIGNAL, 5, 2) == pytest.approx(expected, abs=1e-12)


def test_even_windows_as_scipy():
    # scipy since 1.9 (docs) takes even windows; the interior is the fit half a sample after the point
    ramp = np.arange(12, dtype=np.float64)
    assert savgol_filter(ramp, 8, 1) - ramp == pytest.approx([0, 0, 0, 0, 0.5, 0.5, 0.5, 0.5, 0, 0, 0, 0], abs=1e-12)
    # scipy 1.17.1's output
    assert savgol_filter(SIGNAL, 4, 2) == pytest.approx([1.55, 3.35, 3.75, 1.375, 0.375, 0.25, 2.25, 4.0, 9.0])
    assert savgol_filter(SIGNAL, 6, 3, deriv=1, delta=0.5) == pytest.approx(
        [5.11904762, 1.61904762, -0.88095238, -4.37962963, -1.07539683, 1.63624339, 3.41798942, 7.81481481,
         13.32275132])


def test_the_window_may_span_the_whole_signal():
    assert savgol_filter(SIGNAL, 9, 2) == pytest.approx(np.polyval(np.polyfit(np.arange(9), SIGNAL, 2), np.arange(9)))
    assert savgol_filter(SIGNAL[:1], 1, 0) == pytest.approx([2.0])


@pytest.mark.parametrize(("args", "error"), [
    ((SIGNAL, 5, 5), ValueError),  # polyorder must be less than window_length
    ((SIGNAL, 11, 2), ValueError),  # interp: window_length <= len
    ((SIGNAL, 0, 0), ValueError),
    ((SIGNAL, 5, -1), ValueError),
    ((SIGNAL, 5, 2, -1), ValueError),
    ((SIGNAL[:0], 1, 0), ValueError),
    ((SIGNAL.reshape(3, 3), 3, 1), ValueError),  # 1-D only
    ((SIGNAL, 5.0, 2), TypeError),
    ((SIGNAL, 5, 2.0), TypeError),
])
def test_argument_errors(args, error):
    with pytest.raises(error):
        savgol_filter(*args)


@settings(max_examples=80, deadline=None)
@given(st.data(), st.integers(1, 12), st.integers(0, 3), st.integers(0, 4),
       st.floats(-10, 10), st.floats(-10, 10), st.floats(0.05, 2.0))
def test_linear(data, window, polyorder, deriv, a, b, delta):
    polyorder = min(polyorder, window - 1)
    length = data.draw(st.integers(window, 30))
    signals = st.lists(st.floats(-100, 100), min_size=length, max_size=length).map(np.array)
    y1, y2 = data.draw(signals), data.draw(signals)

    def f(y: np.ndarray) -> np.ndarray:
        return savgol_filter(y, window, polyorder, deriv, delta)

    scale = (abs(a) + abs(b)) * 100 / delta**deriv
    assert f(a * y1 + b * y2) == pytest.approx(a * f(y1) + b * f(y2), abs=1e-9 * max(scale, 1.0))
