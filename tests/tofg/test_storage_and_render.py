"""The factorised storage form round-trips bit for bit; static maps cached on disk load back equal
(and a damaged cache is rebuilt); `tofg-data render` draws a sample and names bad input."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.data import app
from tests.tofg.builders import ours
from tests.tofg.worlds import Vehicle, straight_lane_world
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig, preset
from tofg_data.tofg.factorised import factorise, is_factorised, materialise
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_data.tofg.static_cache import cached_static_map, static_map_key
from tofg_data.tofg.static_map import build_static_map


@pytest.fixture(scope="module")
def scenarios(exact_scenes, tmp_path_factory):
    table = mine(exact_scenes, MineConfig(kind="random", spacing_s=5.0, seed=1)).scenarios
    path = tmp_path_factory.mktemp("render") / "scenarios.parquet"
    write_scenarios(table, path)
    return path


def assert_same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for name in a:
        assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
        assert np.array_equal(a[name], b[name]), name


def test_factorised_form_round_trips_exactly(exact_scenes, scenarios) -> None:
    sampler = ScenarioSampler(exact_scenes, preset("fast"))
    rows = pl.read_parquet(scenarios).head(6).to_dicts()
    moving = Vehicle(pose=lambda t: (10.0 + 3.0 * t, 0.0, 0.1 * t), velocity=(3.0, 0.0))
    hand = ours(*straight_lane_world(vehicles=(moving,)), TofgConfig(map_radius_m=1000.0))
    for sample in [sampler.build(r) for r in rows] + [hand]:
        stored = factorise(sample)
        assert is_factorised(stored) and "node_features" not in stored
        assert stored["occupied_index"].size == int(sample["node_features"][:, 4].sum())
        assert_same(materialise(stored), sample)
        assert materialise(sample) is sample  # a materialised form passes through


def test_factorise_refuses_what_would_not_round_trip() -> None:
    sample = ours(*straight_lane_world(), TofgConfig(map_radius_m=1000.0))
    sample["node_features"][-1, 0] += 1.0  # a node moved in the last frame only
    with pytest.raises(ValueError, match="differ between frames"):
        factorise(sample)


def test_static_map_cache_loads_back_equal_and_rebuilds_damage(exact_scenes, tmp_path) -> None:
    location = "sg-one-north"
    config = preset("fast")
    first = cached_static_map(exact_scenes, location, config, tmp_path)
    (path,) = tmp_path.glob("static-*.npz")
    again = cached_static_map(exact_scenes, location, config, tmp_path)
    for part in ("segments", "lane_graph"):
        a, b = getattr(first, part), getattr(again, part)
        for f in fields(a.segments):
            assert np.array_equal(getattr(a.segments, f.name), getattr(b.segments, f.name)), f.name
        for f in fields(a.edges):
            assert np.array_equal(getattr(a.edges, f.name), getattr(b.edges, f.name)), f.name
        assert np.array_equal(a.lane_id, b.lane_id) and np.array_equal(a.lane_box, b.lane_box)
    path.write_bytes(path.read_bytes()[:100])  # truncated: rebuilt, not trusted
    rebuilt = cached_static_map(exact_scenes, location, config, tmp_path)
    assert np.array_equal(rebuilt.segments.edges.dst, first.segments.edges.dst)
    assert static_map_key(exact_scenes, location, config) != static_map_key(exact_scenes, location, preset("paper"))
    fresh = build_static_map(SceneMap.read(exact_scenes, location), config)
    assert np.array_equal(fresh.segments.segments.mid_x, first.segments.segments.mid_x)


def test_render_draws_a_sample(exact_scenes, scenarios, tmp_path) -> None:
    out = tmp_path / "sample.png"
    result = CliRunner().invoke(app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                      "--scenario", "1", "--preset", "fast", "--edges", "all", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    assert "nodes x 5 frames" in result.output
    token = pl.read_parquet(scenarios)["anchor_token"][2]
    by_token = CliRunner().invoke(app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                        "--scenario", token, "--preset", "fast", "--out", str(tmp_path / "t.png")])
    assert by_token.exit_code == 0 and token in by_token.output


@pytest.mark.parametrize("args, message", [
    (["--scenario", "ffffffffffffffff"], "no scenario 'ffffffffffffffff'"),
    (["--edges", "succ_9"], "unknown edge type 'succ_9'"),
    (["--preset", "huge"], "unknown preset 'huge'"),
])
def test_render_names_bad_input(exact_scenes, scenarios, tmp_path, args, message) -> None:
    result = CliRunner().invoke(app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                      "--out", str(tmp_path / "x.png"), *args])
    assert result.exit_code != 0 and message in result.output


def test_a_config_file_overrides_the_preset(exact_scenes, scenarios, tmp_path) -> None:
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"segment_length_m": 2.0, "map_radius_m": 20.0, "lateral_edges": False}))
    result = CliRunner().invoke(app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                      "--config", str(config), "--out", str(tmp_path / "c.png")])
    assert result.exit_code == 0, result.output
    config.write_text(json.dumps({"segment_lenght_m": 2.0}))
    bad = CliRunner().invoke(app, ["render", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                   "--config", str(config), "--out", str(tmp_path / "c.png")])
    assert bad.exit_code == 2 and "unknown TOFG config keys: segment_lenght_m" in bad.output
