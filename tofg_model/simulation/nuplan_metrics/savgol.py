"""scipy.signal.savgol_filter with its default mode="interp", in numpy: the nuPlan devkit smooths and
differentiates every comfort quantity with it, and scipy is not a dependency of the project.

A Savitzky-Golay filter fits a polynomial of degree ``polyorder`` to each window of
``window_length`` samples by least squares and takes the fit's ``deriv``-th derivative. Inside the
signal that is one fixed linear combination of the window's samples, so a correlation with the
coefficients. In mode "interp" the first and last ``window_length // 2`` samples, whose centred
window would stick out, take the polynomial fitted to the first (last) full window instead.

Like scipy, an even ``window_length`` is accepted (its 1.7 docs still demand odd, 1.9 on do not; the
devkit filters accelerations with a window of 8): its coefficients are the fit evaluated at the
window's middle, half a sample after the point it is written to, so the interior output at ``i``
is the fit's value at ``i + 0.5``, while the edges are evaluated at their own samples. We keep that
quirk, since matching scipy is the point. The result is float64 (scipy keeps float32 as float32).
"""

from __future__ import annotations

import math
import operator

import numpy as np
from numpy.polynomial import polynomial


def savgol_coefficients(window_length: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(window_length,) weights w with ``sum(w * window)`` = the ``deriv``-th derivative, per unit
    ``delta``, of the least-squares polynomial through the window, taken at the window's middle
    (``(window_length - 1) / 2`` samples from its start). In window order (scipy's ``use="dot"``)."""
    offsets = np.arange(window_length, dtype=np.float64) - (window_length - 1) / 2
    vandermonde = offsets[np.newaxis, :] ** np.arange(polyorder + 1, dtype=np.float64)[:, np.newaxis]
    # The fit's deriv-th derivative at 0 is deriv! times its deriv-th coefficient; the coefficients
    # are pinv(vandermonde.T) @ window, so the weights solve vandermonde @ w = deriv! e_deriv
    # (minimum-norm least squares, as scipy's savgol_coeffs).
    target = np.zeros(polyorder + 1)
    target[deriv] = math.factorial(deriv) / delta**deriv
    return np.linalg.lstsq(vandermonde, target, rcond=None)[0]


def savgol_filter(y: np.ndarray, window_length: int, polyorder: int, deriv: int = 0,
                  delta: float = 1.0) -> np.ndarray:
    """``scipy.signal.savgol_filter(y, window_length, polyorder, deriv, delta)`` (mode "interp") for
    a 1-D ``y``: the ``deriv``-th derivative (divided by ``delta**deriv``) of the degree-``polyorder``
    least-squares polynomial over each window of ``window_length`` samples.

    Raises ValueError, as scipy, unless 0 <= polyorder < window_length <= len(y) and deriv >= 0;
    TypeError for non-integer window_length, polyorder or deriv."""
    window_length, polyorder, deriv = (operator.index(v) for v in (window_length, polyorder, deriv))
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError(f"y must be 1-D, got shape {y.shape}.")
    if polyorder < 0:
        raise ValueError("polyorder must be nonnegative.")
    if deriv < 0:
        raise ValueError("deriv must be nonnegative.")
    if polyorder >= window_length:
        raise ValueError("polyorder must be less than window_length.")
    if window_length > len(y):
        raise ValueError("If mode is 'interp', window_length must be less than or equal to the size of x.")
    if deriv > polyorder:  # the fit's derivative of that order vanishes everywhere
        return np.zeros_like(y)

    half = window_length // 2
    out = np.empty_like(y)
    # Interior point i (half <= i < len - half) reads the window starting at i - (window_length - 1 - half):
    # centred for an odd window, its middle half a sample after i for an even one (scipy's
    # convolve1d places an even kernel so).
    windows = np.lib.stride_tricks.sliding_window_view(y, window_length)[2 * half - window_length + 1:]
    out[half:len(y) - half] = windows @ savgol_coefficients(window_length, polyorder, deriv, delta)

    # Edges: fit the first and the last window at once (one column each) on sample positions
    # 0..window_length-1, differentiate, evaluate at the edge samples' own positions.
    position = np.arange(window_length, dtype=np.float64)
    fit = polynomial.polyfit(position, np.column_stack([y[:window_length], y[-window_length:]]), polyorder)
    fit = polynomial.polyder(fit, deriv) / delta**deriv
    out[:half] = polynomial.polyval(position[:half], fit[:, 0])
    out[len(y) - half:] = polynomial.polyval(position[window_length - half:], fit[:, 1])
    return out
