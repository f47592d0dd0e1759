"""Linear probes: how much of a target a set of features explains, linearly, on held-out samples.

A ridge regression (features standardised on the fitting samples, those constant there left out,
the penalty chosen from a grid on the last fifth of them) is fitted on one set of samples and scored on another by the
pooled R^2 over every output column: ``1 - sum of squared errors / sum of squares about the
fitting mean``. A probe of 0 explains nothing beyond the mean; 1 explains everything."""

from __future__ import annotations

import numpy as np

ALPHAS = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0)


def _ridge(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    mean, scale = x.mean(0), x.std(0)
    # a feature constant on the fitting samples carries nothing there; scaled up, the few samples
    # where it is not would be extrapolated wildly, so it gets no weight
    constant = scale < 1e-6
    scale[constant] = np.inf
    z = (x - mean) / scale
    y_mean = y.mean(0)
    gram = z.T @ z + alpha * np.eye(z.shape[1])
    weights = np.linalg.solve(gram, z.T @ (y - y_mean))
    return mean, scale, weights, y_mean


def _r2(fit: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], x: np.ndarray, y: np.ndarray,
        reference_mean: np.ndarray) -> float:
    mean, scale, weights, y_mean = fit
    predicted = ((x - mean) / scale) @ weights + y_mean
    total = float(((y - reference_mean) ** 2).sum())
    return 1.0 - float(((y - predicted) ** 2).sum()) / total if total > 0 else float("nan")


def probe_r2(x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray) -> float:
    """R^2 on (``x_test``, ``y_test``) of the ridge probe fitted on (``x_fit``, ``y_fit``); rows are
    samples, float64 is used throughout."""
    x_fit, y_fit = np.asarray(x_fit, np.float64), np.asarray(y_fit, np.float64)
    x_test, y_test = np.asarray(x_test, np.float64), np.asarray(y_test, np.float64)
    if len(x_fit) < 10:
        raise ValueError(f"a probe needs at least 10 fitting samples, got {len(x_fit)}")
    cut = len(x_fit) * 4 // 5
    best = max(ALPHAS, key=lambda a: _r2(_ridge(x_fit[:cut], y_fit[:cut], a), x_fit[cut:], y_fit[cut:],
                                         y_fit[:cut].mean(0)))
    return _r2(_ridge(x_fit, y_fit, best), x_test, y_test, y_fit.mean(0))
