"""The devkit's own query shapes (docs/NUPLAN_FORMAT.md §1.6, §3.1, §3.2 and §8),
in our words, give what the devkit expects on synth logs: no devkit needed to know that its
scenario builder would work on them."""

from __future__ import annotations

import sqlite3

import pytest

SAMPLE_WINDOW_US = (-3_000_000, 12_000_000)  # 15 s starting 3 s before the anchor


@pytest.fixture(params=[0, 1], ids=["log0", "log1"])
def con(request, exact_world):
    c = sqlite3.connect(f"file:{exact_world.logs[request.param]}?mode=ro", uri=True)
    yield c
    c.close()


def _valid_scene_frames(con) -> list[tuple[bytes, int, str]]:
    """Scenario candidates: every lidar_pc of a valid scene (not the first two or last two by
    name), typed by its alphabetically last tag or 'unknown', with a goal that exists."""
    return con.execute("""
        WITH ordered AS (
            SELECT token, name, ROW_NUMBER() OVER (ORDER BY name ASC) AS row_num,
                   COUNT(*) OVER () AS n FROM scene),
        valid AS (SELECT token FROM ordered WHERE row_num > 2 AND row_num <= n - 2)
        SELECT lp.token, lp.timestamp, COALESCE(MAX(st.type), 'unknown')
        FROM lidar_pc lp
        JOIN valid v ON v.token = lp.scene_token
        JOIN scene s ON s.token = lp.scene_token
        JOIN ego_pose goal ON goal.token = s.goal_ego_pose_token
        LEFT JOIN scenario_tag st ON st.lidar_pc_token = lp.token
        GROUP BY lp.token ORDER BY lp.timestamp ASC NULLS LAST""").fetchall()


def test_scenario_enumeration_finds_candidates_in_valid_scenes(con):
    candidates = _valid_scene_frames(con)
    n_scenes = con.execute("SELECT COUNT(*) FROM scene").fetchone()[0]
    frames_per_scene = con.execute("SELECT COUNT(*) FROM lidar_pc").fetchone()[0] // n_scenes
    assert len(candidates) == (n_scenes - 4) * frames_per_scene
    assert {t for *_, t in candidates} - {"unknown"}  # some frames carry tags


def test_fifteen_second_windows_give_150_or_151_iterations(con):
    """A tagged scenario far enough from the log's ends has 150 or 151 frames at 10 Hz."""
    first, last = con.execute("SELECT MIN(timestamp), MAX(timestamp) FROM lidar_pc").fetchone()
    inside = [(tok, ts) for tok, ts, _ in _valid_scene_frames(con)
              if ts + SAMPLE_WINDOW_US[0] >= first and ts + SAMPLE_WINDOW_US[1] <= last]
    assert inside
    for _, ts in inside[:: max(1, len(inside) // 10)]:
        rows = con.execute("""
            SELECT COUNT(*) FROM (
                SELECT ROW_NUMBER() OVER (ORDER BY timestamp ASC) AS row_num FROM lidar_pc
                WHERE timestamp BETWEEN ? AND ?) WHERE (row_num - 1) % 2 = 0""",
                           (ts + SAMPLE_WINDOW_US[0], ts + SAMPLE_WINDOW_US[1])).fetchone()[0]
        assert rows in (150, 151)


def test_ego_state_boxes_goal_route_and_lights_at_an_anchor(con):
    token = _valid_scene_frames(con)[0][0]
    ego = con.execute("""SELECT ep.x, ep.y, ep.qw, ep.qz, ep.vx, ep.vy, ep.acceleration_x, lp.timestamp
                         FROM ego_pose ep JOIN lidar_pc lp ON lp.ego_pose_token = ep.token WHERE lp.token = ?""",
                      (token,)).fetchall()
    assert len(ego) == 1
    boxes = con.execute("""SELECT c.name, lb.x, lb.y, lb.yaw, lb.width, lb.length, lb.height, lb.vx, lb.vy,
                                  lb.token, lb.track_token, lp.timestamp
                           FROM lidar_box lb JOIN track t ON t.token = lb.track_token
                           JOIN category c ON c.token = t.category_token
                           JOIN lidar_pc lp ON lp.token = lb.lidar_pc_token WHERE lp.token = ?""", (token,)).fetchall()
    all_boxes = con.execute("SELECT COUNT(*) FROM lidar_box WHERE lidar_pc_token = ?", (token,)).fetchone()[0]
    assert len(boxes) == all_boxes > 0  # no box vanishes in the devkit's join
    goal = con.execute("""SELECT ep.x, ep.y FROM ego_pose ep JOIN scene s ON s.goal_ego_pose_token = ep.token
                          JOIN lidar_pc lp ON lp.scene_token = s.token WHERE lp.token = ?""", (token,)).fetchall()
    assert len(goal) == 1
    (route,), = con.execute("""SELECT s.roadblock_ids FROM scene s JOIN lidar_pc lp ON lp.scene_token = s.token
                               WHERE lp.token = ?""", (token,)).fetchall()
    assert all(part.isdigit() for part in route.split(" "))
    (map_name,), = con.execute("""SELECT l.map_version FROM log l JOIN lidar ld ON ld.log_token = l.token
                                  JOIN lidar_pc lp ON lp.lidar_token = ld.token WHERE lp.token = ?""",
                               (token,)).fetchall()
    assert map_name in ("us-nv-las-vegas-strip", "sg-one-north")
    codes = con.execute("""SELECT CASE WHEN tl.status = 'green' THEN 0 WHEN tl.status = 'yellow' THEN 1
                                       WHEN tl.status = 'red' THEN 2 ELSE 3 END
                           FROM lidar_pc lp JOIN traffic_light_status tl ON lp.token = tl.lidar_pc_token""").fetchall()
    assert {c for c, in codes} <= {0, 1, 2}  # exact world: no unknowns
