"""The invariants of docs/NUPLAN_FORMAT.md §1.5 (and §8) on synth output,
checked with plain sqlite3 so they do not depend on our own reader."""

from __future__ import annotations

import json
import re
import sqlite3

import numpy as np
import pytest

from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.nuplan.schema import CATEGORIES, TABLES, TRAFFIC_LIGHT_STATUSES

LOG_NAME = re.compile(r"^\d{4}\.\d{2}\.\d{2}\.\d{2}\.\d{2}\.\d{2}_veh-\d{2}_(\d{5})_(\d{5})$")


def _q(con: sqlite3.Connection, sql: str) -> list[tuple]:
    return con.execute(sql).fetchall()


class _Log(sqlite3.Connection):
    path = None


@pytest.fixture(params=[0, 1], ids=["log0", "log1"])
def con(request, exact_world):
    path = exact_world.logs[request.param]
    c = sqlite3.connect(f"file:{path}?mode=ro", uri=True, factory=_Log)
    c.path = path
    yield c
    c.close()


def test_all_twelve_tables_with_every_column(con):
    for table in TABLES:
        cols = [r[1] for r in _q(con, f"PRAGMA table_info({table.name})")]
        assert cols == list(table.column_names)
    assert _q(con, "PRAGMA journal_mode")[0][0] == "delete"


def test_tokens_are_8_byte_blobs_shaped_like_uuid5(con):
    for table in TABLES:
        for col in table.columns:
            if not col.is_token:
                continue
            bad = _q(con, f"SELECT COUNT(*) FROM {table.name} WHERE {col.name} IS NOT NULL "
                          f"AND (typeof({col.name}) != 'blob' OR length({col.name}) != 8)")
            assert bad == [(0,)], (table.name, col.name)
    hexes = [r[0] for r in _q(con, "SELECT lower(hex(token)) FROM lidar_pc")]
    assert all(h[12] == "5" for h in hexes)
    assert len(set(hexes)) == len(hexes)


def test_one_merged_point_cloud_lidar_used_by_every_frame(con):
    assert _q(con, "SELECT COUNT(*) FROM lidar WHERE channel = 'MergedPointCloud'") == [(1,)]
    assert _q(con, "SELECT COUNT(*) FROM lidar") == [(1,)]
    assert _q(con, "SELECT COUNT(*) FROM lidar_pc WHERE lidar_token != (SELECT token FROM lidar)") == [(0,)]


def test_lidar_frames_20hz_strictly_increasing_one_chain(con):
    rows = _q(con, "SELECT token, prev_token, next_token, timestamp FROM lidar_pc ORDER BY timestamp")
    ts = np.array([r[3] for r in rows])
    assert (np.abs(np.diff(ts) - 50_000) <= 500).all()
    for i, (_, prev, nxt, _) in enumerate(rows):
        assert prev == (rows[i - 1][0] if i else None)
        assert nxt == (rows[i + 1][0] if i + 1 < len(rows) else None)
    assert _q(con, "SELECT COUNT(*) FROM lidar_pc lp LEFT JOIN ego_pose ep ON ep.token = lp.ego_pose_token "
                   "WHERE ep.token IS NULL") == [(0,)]
    assert _q(con, "SELECT COUNT(*) FROM lidar_pc lp LEFT JOIN scene s ON s.token = lp.scene_token "
                   "WHERE s.token IS NULL") == [(0,)]


def test_log_name_pattern_matches_frame_count(con):
    (logfile, map_version, location), = _q(con, "SELECT logfile, map_version, location FROM log")
    assert logfile == con.path.stem
    start, end = map(int, LOG_NAME.match(logfile).groups())
    assert (end - start) * 20 == _q(con, "SELECT COUNT(*) FROM lidar_pc")[0][0]
    assert map_version in {loc.map_name for loc in LOCATIONS}
    assert location == {loc.map_name: loc.log_location for loc in LOCATIONS}[map_version]


def test_ego_pose_about_100hz_in_utm_of_the_city(con):
    (map_version,), = _q(con, "SELECT map_version FROM log")
    epsg = {loc.map_name: loc.epsg for loc in LOCATIONS}[map_version]
    assert _q(con, "SELECT DISTINCT epsg FROM ego_pose") == [(epsg,)]
    (n, t0, t1), = _q(con, "SELECT COUNT(*), MIN(timestamp), MAX(timestamp) FROM ego_pose")
    assert abs((n - 1) / ((t1 - t0) / 1e6) - 100.0) < 1.0
    # the linked pose is the nearest in time, but never the same timestamp
    gaps = _q(con, "SELECT ABS(ep.timestamp - lp.timestamp) FROM lidar_pc lp JOIN ego_pose ep "
                   "ON ep.token = lp.ego_pose_token")
    assert max(g for g, in gaps) <= 5_100


def test_at_least_five_scenes_in_time_order_with_goals_and_routes(con, exact_world):
    scenes = _q(con, "SELECT s.name, MIN(lp.timestamp), s.goal_ego_pose_token, s.roadblock_ids FROM scene s "
                     "JOIN lidar_pc lp ON lp.scene_token = s.token GROUP BY s.token ORDER BY s.name")
    assert len(scenes) >= 5
    assert [s[1] for s in scenes] == sorted(s[1] for s in scenes)
    assert all(re.fullmatch(r"scene-\d{4}", s[0]) for s in scenes)
    goals = {r[0] for r in _q(con, "SELECT token FROM ego_pose")}
    assert all(s[2] in goals for s in scenes)
    (map_version,), = _q(con, "SELECT map_version FROM log")
    version = json.loads((exact_world.maps / "nuplan-maps-v1.0.json").read_text())[map_version]["version"]
    gpkg = sqlite3.connect(exact_world.maps / map_version / version / "map.gpkg")
    ids = {str(r[0]) for r in gpkg.execute("SELECT fid FROM lane_groups_polygons UNION "
                                           "SELECT fid FROM lane_group_connectors")}
    gpkg.close()
    for *_, route in scenes:
        assert route and set(route.split(" ")) <= ids


def test_boxes_tracks_categories_lights(con):
    names = [r[0] for r in _q(con, "SELECT name FROM category ORDER BY name")]
    assert names == sorted(CATEGORIES)
    assert _q(con, "SELECT COUNT(*) FROM lidar_box lb LEFT JOIN track t ON t.token = lb.track_token "
                   "LEFT JOIN category c ON c.token = t.category_token WHERE c.name IS NULL") == [(0,)]
    statuses = {r[0] for r in _q(con, "SELECT DISTINCT status FROM traffic_light_status")}
    assert statuses <= set(TRAFFIC_LIGHT_STATUSES)
    # box chains: next/prev follow the same track on consecutive frames
    bad = _q(con, """
        SELECT COUNT(*) FROM lidar_box a JOIN lidar_box b ON b.token = a.next_token
        JOIN lidar_pc pa ON pa.token = a.lidar_pc_token JOIN lidar_pc pb ON pb.token = b.lidar_pc_token
        WHERE b.prev_token != a.token OR b.track_token != a.track_token OR pa.next_token != pb.token""")
    assert bad == [(0,)]
    assert _q(con, "SELECT COUNT(*) FROM lidar_box WHERE next_token IS NULL") == \
        _q(con, "SELECT COUNT(DISTINCT track_token) FROM lidar_box")


def test_traffic_light_rows_name_real_connectors(exact_world):
    index = json.loads((exact_world.maps / "nuplan-maps-v1.0.json").read_text())
    seen = 0
    for path in exact_world.logs:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        (map_version,), = _q(con, "SELECT map_version FROM log")
        ids = {r[0] for r in _q(con, "SELECT DISTINCT lane_connector_id FROM traffic_light_status")}
        con.close()
        gpkg = sqlite3.connect(exact_world.maps / map_version / index[map_version]["version"] / "map.gpkg")
        lights = {int(f) for r in gpkg.execute("SELECT traffic_light_stop_line_fids, fid FROM lane_connectors")
                  if r[0] for f in [r[1]]}
        gpkg.close()
        assert ids <= lights  # only connectors that have a traffic light
        seen += len(ids)
    assert seen > 0


def test_maps_root_has_all_four_cities(exact_world):
    index = json.loads((exact_world.maps / "nuplan-maps-v1.0.json").read_text())
    assert set(index) == {loc.map_name for loc in LOCATIONS}
    for loc in LOCATIONS:
        assert index[loc.map_name]["version"] == loc.map_version
        assert (exact_world.maps / loc.map_name / loc.map_version / "map.gpkg").is_file()
