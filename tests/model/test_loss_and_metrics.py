"""The imitation loss and the ADE / FDE / AHE / FHE metrics against values computed by hand, angle
wrap-around included, and MetricTotals' accumulation, merging and state round trip."""

from __future__ import annotations

import math

import pytest
import torch

from tofg_model.loss import imitation_loss
from tofg_model.metrics import METRICS, MetricTotals, trajectory_errors, wrap_angle

PI = math.pi


def trajectories() -> tuple[torch.Tensor, torch.Tensor]:
    """Two samples of 3 steps. Sample 0: (x, y) errors 3-4-5, 0, 6-8-10; yaw errors 0.1, a pair
    either side of +-pi that is 0.2 apart, and 0. Sample 1: exact positions; yaw error 2 pi + 0.3."""
    target = torch.tensor([
        [[0.0, 0.0, 0.0], [1.0, 1.0, -3.04159], [2.0, 0.0, 0.5]],
        [[5.0, 5.0, 1.0], [6.0, 5.0, 1.0], [7.0, 5.0, 1.0]],
    ], dtype=torch.float64)
    pred = torch.tensor([
        [[3.0, 4.0, 0.1], [1.0, 1.0, 3.04159], [8.0, 8.0, 0.5]],
        [[5.0, 5.0, 1.0], [6.0, 5.0, 1.0], [7.0, 5.0, 1.0 + 2 * PI + 0.3]],
    ], dtype=torch.float64)
    return pred, target


def test_wrap_angle_by_hand():
    angles = torch.tensor([0.0, 1.0, PI, -PI, 1.5 * PI, -1.5 * PI, 2 * PI + 0.1, -7 * PI + 0.25], dtype=torch.float64)
    expected = torch.tensor([0.0, 1.0, -PI, -PI, -0.5 * PI, 0.5 * PI, 0.1, -PI + 0.25], dtype=torch.float64)
    torch.testing.assert_close(wrap_angle(angles), expected, rtol=0, atol=1e-12)


def test_wrap_angle_stays_below_pi_where_float32_rounding_would_give_pi():
    just_below = torch.nextafter(torch.tensor(-PI, dtype=torch.float32), torch.tensor(-4.0))
    out = wrap_angle(torch.stack([just_below, torch.tensor(-PI, dtype=torch.float32)]))
    assert (out >= -PI).all() and (out < PI).all(), out


def test_trajectory_errors_by_hand():
    pred, target = trajectories()
    errors = trajectory_errors(pred, target)
    assert set(errors) == set(METRICS)
    wrapped = 2 * PI - 2 * 3.04159  # the +-pi pair: 6.08318 apart raw, 0.2 after wrapping
    expected = {
        "ade": [(5 + 0 + 10) / 3, 0.0],
        "fde": [10.0, 0.0],
        "ahe": [(0.1 + wrapped + 0) / 3, 0.3 / 3],
        "fhe": [0.0, 0.3],
    }
    for name, values in expected.items():
        assert errors[name].shape == (2,)
        torch.testing.assert_close(errors[name], torch.tensor(values, dtype=torch.float64), rtol=0, atol=1e-9,
                                   msg=name)


def test_imitation_loss_by_hand():
    pred, target = trajectories()
    wrapped = 2 * PI - 2 * 3.04159
    distance = [5 + 0 + 10, 0.0]
    heading = [0.1 + wrapped + 0, 0.3]
    for weight in (0.0, 1.0, 2.5):
        expected = sum(d + weight * h for d, h in zip(distance, heading)) / 2
        assert imitation_loss(pred, target, heading_weight=weight).item() == pytest.approx(expected, abs=1e-9)
    assert imitation_loss(pred, target).item() == pytest.approx((15 + 0.1 + wrapped + 0.3) / 2, abs=1e-9)


def test_loss_gradient_is_finite_at_zero_error():
    _, target = trajectories()
    pred = target.clone().requires_grad_()
    loss = imitation_loss(pred, target)
    loss.backward()
    assert loss.item() == 0.0
    assert torch.equal(pred.grad[..., :2], torch.zeros_like(pred.grad[..., :2]))
    assert torch.isfinite(pred.grad).all()


def test_shapes_are_checked():
    pred, target = trajectories()
    with pytest.raises(ValueError, match=r"\(B, steps, 3\)"):
        imitation_loss(pred[..., :2], target[..., :2])
    with pytest.raises(ValueError, match=r"\(B, steps, 3\)"):
        trajectory_errors(pred, target[:1])


def test_metric_totals_accumulate_merge_and_round_trip_their_state():
    pred, target = trajectories()
    first = trajectory_errors(pred[:1], target[:1])
    second = trajectory_errors(pred[1:], target[1:])
    both = trajectory_errors(pred, target)

    totals = MetricTotals()
    assert totals.count == 0 and all(math.isnan(v) for v in totals.means().values())
    totals.add(first)
    totals.add(second)
    assert totals.count == 2
    expected = {name: both[name].mean().item() for name in METRICS}
    assert totals.means() == pytest.approx(expected, abs=1e-12)

    # two "processes", merged directly and through summed states (what all_reduce SUM does)
    a, b = MetricTotals(), MetricTotals()
    a.add(first)
    b.add(second)
    summed = MetricTotals.from_state(a.state() + b.state())
    assert summed.count == 2 and summed.means() == pytest.approx(expected, abs=1e-12)
    assert a.merge(b) is a
    assert a.means() == pytest.approx(expected, abs=1e-12)
    assert torch.equal(a.state(), totals.state())
    assert a.state().dtype == torch.float64 and a.state().shape == (5,)

    with pytest.raises(ValueError, match="shape"):
        MetricTotals.from_state(torch.zeros(4))


def test_metric_totals_ignore_gradients():
    pred, target = trajectories()
    pred = pred.clone().requires_grad_()
    totals = MetricTotals()
    totals.add(trajectory_errors(pred, target))
    assert not totals.state().requires_grad
