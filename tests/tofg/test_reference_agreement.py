"""The worked check of docs/TOFG_SPEC.md §9 on both builders, and our builder against the
independent reference (tests/tofg/reference_tofg.py) on synthetic logs, node for node and edge for
edge (docs/TOFG_SPEC.md §10.13)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.tofg.reference_tofg import reference_build
from tests.tofg.worlds import straight_lane_world
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import TofgConfig, preset
from tofg_data.tofg.sample import FEATURE, TENSORS, EdgeType, decode_provenance, pred, succ
from tofg_data.tofg.static_map import build_static_map

T, N = 5, 100  # history frames; segments of the 30 m lane at 0.3 m
# the ego at (-200, 0), off the map; radii that take in the whole world
WHOLE_WORLD = TofgConfig(map_radius_m=1000.0, agent_radius_m=1000.0)
FEATURE_TOLERANCE = 1e-5  # docs/TOFG_SPEC.md §10.13
ANCHORS_PER_LOG = 3
# the angle column of each float tensor
ANGLES = {"node_features": FEATURE["flow_yaw"], "agent_history": 2, "target": 2}


def edges_of(sample: dict[str, np.ndarray], kind: EdgeType) -> list[tuple[int, int]]:
    mask = sample["edge_type"] == kind
    return list(zip(sample["edge_index"][0, mask].tolist(), sample["edge_index"][1, mask].tolist()))


def occupied_by_frame(sample: dict[str, np.ndarray], n: int) -> list[list[int]]:
    occupied = sample["node_features"][:, FEATURE["occupied"]].reshape(-1, n)
    return [np.flatnonzero(row).tolist() for row in occupied]


def test_worked_check_of_spec_9(build) -> None:
    scene_map, log, anchor = straight_lane_world()
    sample = build(scene_map, log, anchor, WHOLE_WORLD)

    assert list(sample) == list(TENSORS)
    for name, (dtype, _) in TENSORS.items():
        assert sample[name].dtype == dtype, name
    features = sample["node_features"]
    assert features.shape == (T * N, 16)
    segment = np.tile(np.arange(N), T)
    np.testing.assert_allclose(features[:, FEATURE["mid_x"]], 200.0 + 0.3 * segment + 0.15, atol=1e-5)
    np.testing.assert_allclose(features[:, [FEATURE["mid_y"], FEATURE["vec_y"]]], 0.0, atol=1e-6)
    np.testing.assert_allclose(features[:, FEATURE["vec_x"]], 0.3, atol=1e-6)
    # exact 20 Hz: -1.125 s and -0.375 s fall midway between frames and take the earlier one
    np.testing.assert_allclose(features[:, FEATURE["time_s"]], np.repeat([-1.5, -1.15, -0.75, -0.4, 0.0], N))
    assert np.all(features[:, FEATURE["tl_none"]] == 1) and np.all(features[:, FEATURE["on_route"]] == 1)

    # 4-scale geometric edges: 2 * (99 + 98 + 97 + 96) = 780 per frame, 3,900 in all
    for n in range(1, 5):
        expected = sorted((k * N + i, k * N + i + n) for k in range(T) for i in range(N - n))
        assert edges_of(sample, succ(n)) == expected
        assert sorted(edges_of(sample, pred(n))) == sorted((b, a) for a, b in expected)
    assert int(np.sum(sample["edge_type"] <= EdgeType.PRED_4)) == 3900

    # the box spans [7.75, 12.25] along the lane: segments 25..40 overlap it in every frame
    assert occupied_by_frame(sample, N) == [list(range(25, 41))] * T
    occupied = features[:, FEATURE["occupied"]] == 1
    np.testing.assert_array_equal(features[occupied][:, FEATURE["flow_vx"]:FEATURE["flow_yaw_rate"] + 1], 0.0)
    assert not np.any(features[:, FEATURE["occupant_is_ego"]])
    assert len(sample["ego_nodes"]) == 0

    # temporal: the same segment in consecutive frames, 4 x 16; no interaction with one occupant
    assert edges_of(sample, EdgeType.TEMPORAL) == [((k - 1) * N + i, k * N + i) for k in range(1, T)
                                                  for i in range(25, 41)]
    assert len(edges_of(sample, EdgeType.INTERACT)) == 0
    assert len(sample["edge_type"]) == 3900 + 64
    order = np.lexsort((sample["edge_index"][1], sample["edge_index"][0], sample["edge_type"]))
    np.testing.assert_array_equal(order, np.arange(len(order)))

    # baselines: the ego at rest, then the vehicle; the lane at 2 m in 15 nodes
    np.testing.assert_allclose(sample["target"], 0.0, atol=1e-6)
    assert sample["agent_history"].shape == (2, T, 7) and sample["agent_valid"].all()
    np.testing.assert_allclose(sample["agent_history"][1, :, :3], [[210.0, 0.0, 0.0]] * T)
    assert len(sample["lane_ids"]) == 15 and set(sample["lane_ids"].tolist()) == {1}
    assert np.bincount(sample["lane_edge_type"]).tolist() == [14, 0, 0, 0, 14]
    assert decode_provenance(sample["provenance"])["anchor_token"] == log.frame_token[anchor]


# ---------------------------------------------------------------------------------------------
# agreement with the builder on synthetic logs


def spread_anchors(log: SceneLog, config: TofgConfig, count: int) -> list[int]:
    """``count`` anchors spread over the frames that have a full history and future."""
    ts = log.frame_timestamp_us
    first = int(np.searchsorted(ts, ts[0] + config.history_s * 1e6)) + 1
    last = int(np.searchsorted(ts, log.pose_timestamp_us[-1] - config.future_steps * config.future_step_s * 1e6)) - 1
    return np.linspace(first, last, count + 2).astype(int)[1:-1].tolist()


def differences(reference: dict[str, np.ndarray], built: dict[str, np.ndarray]) -> list[str]:
    """What differs between two samples: features beyond the tolerance, any edge, any other value."""
    problems = []
    if list(built) != list(reference):
        return [f"tensor names {list(built)} != {list(reference)}"]
    for name, ref in reference.items():
        got = built[name]
        if got.dtype != ref.dtype or got.shape != ref.shape:
            problems.append(f"{name}: {got.dtype}{got.shape} != reference {ref.dtype}{ref.shape}")
        elif ref.dtype == np.float32:
            diff = got.astype(np.float64) - ref
            if name in ANGLES:  # headings compare modulo 2 pi: +pi and -pi are one heading
                diff[..., ANGLES[name]] = np.mod(diff[..., ANGLES[name]] + np.pi, 2 * np.pi) - np.pi
            bad = np.argwhere(np.abs(diff) > FEATURE_TOLERANCE)
            if len(bad):
                where = ", ".join(f"{tuple(i)}: {got[tuple(i)]} vs {ref[tuple(i)]}" for i in bad[:8])
                problems.append(f"{name}: {len(bad)} values off by > {FEATURE_TOLERANCE}: {where}")
        elif not np.array_equal(got, ref):
            problems.append(f"{name} differs")
    for index, types in (("edge_index", "edge_type"), ("lane_edge_index", "lane_edge_type")):
        ref = set(zip(reference[types].tolist(), *reference[index].tolist()))
        got = set(zip(built[types].tolist(), *built[index].tolist()))
        if ref != got:
            problems.append(f"{index}: missing (type, src, dst) {sorted(ref - got)[:8]}, "
                            f"extra {sorted(got - ref)[:8]} ({len(ref - got)} / {len(got - ref)})")
    return problems


def test_builder_agrees_with_the_reference(request: pytest.FixtureRequest) -> None:
    exact_scenes: Path = request.getfixturevalue("exact_scenes")
    config = preset("fast")
    markers = sorted(p for p in (exact_scenes / "_logs").glob("*.json") if not p.name.startswith("map."))
    assert len(markers) == 2
    checked, problems = 0, []
    for marker in markers:
        meta = json.loads(marker.read_text(encoding="utf-8"))
        scene_map = SceneMap.read(exact_scenes, meta["location"])
        log = SceneLog.read(exact_scenes, meta["location"], meta["log"])
        static = build_static_map(scene_map, config)
        for anchor in spread_anchors(log, config, ANCHORS_PER_LOG):
            reference = reference_build(scene_map, log, anchor, config)
            assert reference["ego_nodes"].size and np.any(reference["edge_type"] == EdgeType.INTERACT)
            problems += [f"{meta['log']} frame {anchor}: {p}"
                         for p in differences(reference, build_tofg(static, log, anchor, config))]
            checked += 1
    assert checked == 2 * ANCHORS_PER_LOG
    assert not problems, "\n".join(problems)
