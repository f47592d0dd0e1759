"""Linear probes: how much of a target a set of features explains, linearly, on held-out samples.

A ridge regression (features standardised on the fitting samples, those constant there left out
and none scaled up past 100x the median feature's spread, the penalty chosen from a grid by
5-fold cross-validation over contiguous blocks of them) is fitted on one set of samples and scored on another by the
pooled R^2 over every output column: ``1 - sum of squared errors / sum of squares about the
fitting mean``. A probe of 0 explains nothing beyond the mean; 1 explains everything."""

from __future__ import annotations

import numpy as np

ALPHAS = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0)


def _ridge(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    mean, scale = x.mean(0), x.std(0)
    # a feature (nearly) constant on the fitting samples carries (almost) nothing there; scaled up
    # to unit variance, the held-out samples where it is not would be extrapolated wildly, so no
    # feature is scaled up beyond 100x the typical feature's spread, and a constant one gets no weight
    varying = scale[scale >= 1e-6]
    floor = 0.01 * float(np.median(varying)) if len(varying) else 1.0
    scale = np.where(scale < 1e-6, np.inf, np.maximum(scale, floor))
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
    # the penalty by 5-fold cross-validation over contiguous blocks: the samples come in split
    # order, so a block is mostly other drives than the rest, as the held-out samples are
    blocks = np.array_split(np.arange(len(x_fit)), 5)

    def cross_validated(alpha: float) -> float:
        scores = []
        for block in blocks:
            rest = np.setdiff1d(np.arange(len(x_fit)), block)
            scores.append(_r2(_ridge(x_fit[rest], y_fit[rest], alpha), x_fit[block], y_fit[block],
                              y_fit[rest].mean(0)))
        return float(np.mean(scores))

    best = max(ALPHAS, key=cross_validated)
    return _r2(_ridge(x_fit, y_fit, best), x_test, y_test, y_fit.mean(0))
