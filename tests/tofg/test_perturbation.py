"""ChauffeurNet-style perturbations of the ego (tofg_data/tofg/perturbation.py): the displacement
profile's exact values, the displaced log against the logged one, and a perturbed sample whose
target returns onto the logged drive."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.mining.mine import MineConfig, mine
from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.config import preset
from tofg_data.tofg.geometry import to_frame
from tofg_data.tofg.perturbation import EgoPerturbation, effective_lateral_m, lateral_offset_m, perturb_ego
from tofg_data.tofg.sample import decode_provenance
from tofg_data.tofg.scenario_samples import ScenarioSampler

P = EgoPerturbation(lateral_m=1.2)


def test_the_profile_rises_over_the_history_and_falls_over_the_recovery() -> None:
    t = np.array([-3.0, -1.5, -0.75, 0.0, 1.5, 3.0, 4.0])
    d, d_dot = lateral_offset_m(t, P, 1.2)
    # smoothstep(1/2) = 1/2; zero outside [-history_s, recovery_s]
    assert np.allclose(d, [0.0, 0.0, 0.6, 1.2, 0.6, 0.0, 0.0], atol=1e-12)
    # its slope: 1.5 * amplitude / span at the middle of each span, 0 at its ends
    assert np.allclose(d_dot, [0.0, 0.0, 1.5 * 1.2 / 1.5, 0.0, -1.5 * 1.2 / 3.0, 0.0, 0.0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-1.499, 2.999), st.floats(-5, 5))
def test_the_slope_is_the_derivative_of_the_offset(t: float, amplitude: float) -> None:
    h = 1e-6
    (d0, d1), _ = lateral_offset_m(np.array([t - h, t + h]), P, amplitude)
    _, slope = lateral_offset_m(np.array([t]), P, amplitude)
    assert abs((d1 - d0) / (2 * h) - slope[0]) < 1e-4 * max(1.0, abs(amplitude))


@pytest.mark.parametrize("fields, message", [({"lateral_m": 5.5}, "lateral_m"), ({"lateral_m": float("nan")}, "lateral_m"),
                                             ({"recovery_s": 0}, "recovery_s"), ({"history_s": 61}, "history_s"),
                                             ({"min_speed_mps": -1}, "min_speed_mps")])
def test_a_bad_perturbation_is_refused(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        EgoPerturbation(**{"lateral_m": 1.0, **fields})


@pytest.fixture(scope="module")
def moving_row(exact_scenes) -> tuple[dict, SceneLog, int]:
    """The first random anchor of the exact world whose ego is above 2 m/s over the whole window."""
    table = mine(exact_scenes, MineConfig(kind="random", spacing_s=3.0, seed=5)).scenarios
    for row in table.to_dicts():
        log = SceneLog.read(exact_scenes, row["location"], row["log"])
        frame = log.frame_of_token(row["anchor_token"])
        if effective_lateral_m(log, frame, P) == P.lateral_m:
            return {**row, "split": "train"}, log, frame
    pytest.fail("no anchor of the exact world has a moving ego")


def test_the_displaced_log_moves_the_ego_along_its_left_normal(moving_row) -> None:
    _, log, frame = moving_row
    before = {name: getattr(log, name).copy() for name in ("ego_x", "ego_y", "ego_yaw", "pose_x", "pose_y")}
    out = perturb_ego(log, frame, P)
    for name, values in before.items():  # the log itself is not changed
        assert np.array_equal(getattr(log, name), values), name
    yaw = log.ego_yaw[frame]
    assert out.ego_x[frame] - log.ego_x[frame] == pytest.approx(-1.2 * np.sin(yaw), abs=1e-9)
    assert out.ego_y[frame] - log.ego_y[frame] == pytest.approx(1.2 * np.cos(yaw), abs=1e-9)
    assert out.ego_yaw[frame] == pytest.approx(yaw, abs=1e-12)  # the slope is 0 at the anchor
    t = (log.frame_timestamp_us - log.frame_timestamp_us[frame]) / 1e6
    outside = (t <= -P.history_s) | (t >= P.recovery_s)
    assert outside.any() and np.array_equal(out.ego_x[outside], log.ego_x[outside])
    assert np.array_equal(out.ego_yaw[outside], log.ego_yaw[outside])
    pt = (log.pose_timestamp_us - log.frame_timestamp_us[frame]) / 1e6
    shift = np.hypot(out.pose_x - log.pose_x, out.pose_y - log.pose_y)
    assert np.allclose(shift, lateral_offset_m(pt, P, 1.2)[0], atol=1e-9)  # the pose stream too
    assert np.array_equal(out.box_x, log.box_x) and np.array_equal(out.ego_vx, log.ego_vx)


def test_a_slow_ego_is_displaced_less_and_a_standing_one_not_at_all(moving_row) -> None:
    _, log, frame = moving_row
    speed = float(np.hypot(log.ego_vx, log.ego_vy)[frame])
    slow = replace(log, ego_vx=log.ego_vx * (1.0 / speed), ego_vy=log.ego_vy * (1.0 / speed))  # 1 m/s at the anchor
    t = (log.frame_timestamp_us - log.frame_timestamp_us[frame]) / 1e6
    window = (t >= -P.history_s) & (t <= P.recovery_s)
    expected = 1.2 * float(np.hypot(slow.ego_vx, slow.ego_vy)[window].min()) / P.min_speed_mps
    assert effective_lateral_m(slow, frame, P) == pytest.approx(expected, rel=1e-12) and expected < 1.2
    standing = replace(log, ego_vx=np.zeros_like(log.ego_vx), ego_vy=np.zeros_like(log.ego_vy))
    out = perturb_ego(standing, frame, P)
    assert np.array_equal(out.ego_x, log.ego_x) and np.array_equal(out.pose_y, log.pose_y)


def test_a_perturbed_sample_steers_back_onto_the_logged_drive(exact_scenes, moving_row) -> None:
    row, log, frame = moving_row
    sampler = ScenarioSampler(exact_scenes, preset("fast"))
    plain = sampler.build(row)
    assert all(np.array_equal(plain[k], v) for k, v in sampler.build({**row, "perturb_lateral_m": 0.0}).items())
    perturbed = sampler.build({**row, "perturb_lateral_m": 1.2})
    assert decode_provenance(perturbed["provenance"])["perturb_lateral_m"] == 1.2
    assert "perturb_lateral_m" not in decode_provenance(plain["provenance"])
    # past the recovery the target is the logged drive, seen from the displaced anchor
    config = preset("fast")
    steps_s = np.arange(1, config.future_steps + 1) * config.future_step_s
    late = steps_s > P.recovery_s  # at exactly recovery_s the target interpolates a displaced pose
    yaw0 = log.ego_yaw[frame]
    ox, oy = log.ego_x[frame] - 1.2 * np.sin(yaw0), log.ego_y[frame] + 1.2 * np.cos(yaw0)
    gx, gy = to_frame(plain["target"][late, 0].astype(np.float64), plain["target"][late, 1].astype(np.float64),
                      0.0, 0.0, -yaw0)  # logged ego frame -> global offsets
    lx, ly = to_frame(gx + log.ego_x[frame], gy + log.ego_y[frame], ox, oy, yaw0)
    assert np.allclose(perturbed["target"][late, 0], lx, atol=1e-3)
    assert np.allclose(perturbed["target"][late, 1], ly, atol=1e-3)
    assert np.allclose(wrap_angle(perturbed["target"][late, 2] - plain["target"][late, 2]), 0.0, atol=1e-4)
    # the ego starts 1.2 m left of its line and steers right: half a second later it is d(0.5) left of it
    first = lateral_offset_m(np.array([config.future_step_s]), P, 1.2)[0][0] - 1.2
    assert perturbed["target"][0, 1] - plain["target"][0, 1] == pytest.approx(first, abs=0.01) and first < 0
