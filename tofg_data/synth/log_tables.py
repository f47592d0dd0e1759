"""Turn a Recording into nuPlan's 12 log tables, and write the DB and its ground truth.

Times: lidar frames every 50,000 us with a few hundred us of jitter (as real logs show), ego
poses every ~10,000 us interpolated from the simulation (cubic Hermite in position, linear in
heading and speed), so ``ego_pose.timestamp`` never equals a lidar timestamp, as in real files.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa

from tofg_data.nuplan import calibration
from tofg_data.nuplan.log_writer import write_log_db
from tofg_data.nuplan.quaternion import quaternion_from_yaw, wrap_angle
from tofg_data.nuplan.schema import CATEGORIES, LIDAR_CHANNEL, LIDAR_PERIOD_US
from tofg_data.synth import ground_truth
from tofg_data.synth.city import City
from tofg_data.synth.network import Network
from tofg_data.synth.recorder import PED_BASE, STATIC_BASE, LogSpec, Recording
from tofg_data.synth.signals import STATUS_TEXT
from tofg_data.synth.tags import EgoFrames, scenario_tags
from tofg_data.synth.tokens import hex_tokens, make_tokens, name_key, token_array
from tofg_data.synth.traffic import BICYCLE, EGO_REAR_AXLE_TO_CENTER_M

EGO_POSE_PERIOD_US = 10_000
SCENE_S = 20.0
GOAL_AHEAD_S = 10.0  # a scene's mission goal: the ego's pose this long after the scene ends
CAMERAS = ("CAM_F0", "CAM_B0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2")
CATEGORY_DESCRIPTIONS = {
    "vehicle": "Includes all four or more wheeled vehicles, as well as trailers.",
    "bicycle": "Includes bicycles, motorcycles and tricycles.",
    "pedestrian": "All types of pedestrians, incl. strollers and wheelchairs.",
    "traffic_cone": "Cones that are temporarily placed to control the flow of traffic.",
    "barrier": "Solid barriers that can be either temporary or permanent.",
    "czone_sign": "Temporary signs that indicate construction zones.",
    "generic_object": "Animals, debris, pushable/pullable objects, permanent poles.",
}
LIDAR_TRANSLATION = (1.5, 0.0, 1.95)  # roof-mounted, ahead of the rear axle


@dataclass(frozen=True)
class LogStats:
    """Numbers the `synth --report` table and the benchmark print."""

    log_name: str
    location: str
    duration_s: float
    lidar_frames: int
    boxes: int
    objects_per_frame: float
    ego_lane_changes: int
    other_lane_changes: int
    db_bytes: int


def _tokens(spec: LogSpec, table: str, n: int) -> np.ndarray:
    return make_tokens(name_key(spec.log_name, table), n)


def _col(raw: np.ndarray, valid: np.ndarray | None = None) -> pa.Array:
    return token_array(raw, valid)


def _ego_samples(rec: Recording, frame_us: np.ndarray, pose_us: np.ndarray) -> dict[str, np.ndarray]:
    """The ego's box centre and heading at each pose time, between simulation frames (cubic
    Hermite in position with the simulated velocities, linear in heading)."""
    e = rec.ego
    k = np.clip(np.searchsorted(frame_us, pose_us, side="right") - 1, 0, len(frame_us) - 2)
    span = (frame_us[k + 1] - frame_us[k]).astype(float)
    u = (pose_us - frame_us[k]) / span
    dt = span / 1e6
    vx, vy = e["v"] * np.cos(e["yaw"]), e["v"] * np.sin(e["yaw"])
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    x = h00 * e["x"][k] + h10 * dt * vx[k] + h01 * e["x"][k + 1] + h11 * dt * vx[k + 1]
    y = h00 * e["y"][k] + h10 * dt * vy[k] + h01 * e["y"][k + 1] + h11 * dt * vy[k + 1]
    yaw = wrap_angle(e["yaw"][k] + u * wrap_angle(e["yaw"][k + 1] - e["yaw"][k]))
    return {"x": x, "y": y, "yaw": yaw}


def _actor_attributes(rec: Recording, actors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Category name, length, width, height of each actor id."""
    sim, peds, static = rec.sim, rec.pedestrians, rec.static
    cat = np.empty(len(actors), dtype=object)
    dims = np.zeros((len(actors), 3))
    veh = actors < PED_BASE
    ped = (actors >= PED_BASE) & (actors < STATIC_BASE)
    sta = actors >= STATIC_BASE
    v, p, s = actors[veh], actors[ped] - PED_BASE, actors[sta] - STATIC_BASE
    cat[veh] = np.where(sim.category[v] == BICYCLE, "bicycle", "vehicle")
    cat[ped] = "pedestrian"
    cat[sta] = static.category[s]
    dims[veh] = np.column_stack([sim.length[v], sim.width[v], sim.height[v]])
    dims[ped] = np.column_stack([peds.length[p], peds.width[p], peds.height[p]])
    dims[sta] = np.column_stack([static.length[s], static.width[s], static.height[s]])
    return cat, dims[:, 0], dims[:, 1], dims[:, 2]


def write_log(spec: LogSpec, city: City, net: Network, rec: Recording, db_path: Path) -> LogStats:
    """Write ``db_path`` and its ground-truth sidecars from one recording."""
    rng = np.random.default_rng([spec.seed, 7])  # timing jitter and perception noise
    n = rec.n_frames
    ox, oy = city.origin_utm
    t0 = spec.start_timestamp_us
    # one more frame time than lidar frames: the ego's last recorded state
    frame_us = t0 + np.arange(n + 1, dtype=np.int64) * LIDAR_PERIOD_US + rng.integers(-150, 151, n + 1)
    frame_us[0] = t0
    lidar_us = frame_us[:n]
    pose_us = np.arange(t0 + 3_000, frame_us[-1], EGO_POSE_PERIOD_US, dtype=np.int64)
    pose_us = pose_us + rng.integers(-40, 41, len(pose_us))
    n_pose = len(pose_us)
    alt = spec.location.altitude_m

    log_tok = _tokens(spec, "log", 1)
    lidar_tok = _tokens(spec, "lidar", 1)
    pose_tok = _tokens(spec, "ego_pose", n_pose)
    pc_tok = _tokens(spec, "lidar_pc", n)
    cat_tok = make_tokens(name_key("category"), len(CATEGORIES))  # the same in every log, like a taxonomy
    log_col = _col(np.repeat(log_tok, n_pose, axis=0))

    # ---- ego_pose: the rear axle, with body-frame velocity and acceleration of that point
    # (differentiated from its path, so a turning car's rear axle has the small lateral velocity
    # that its geometry implies)
    eg = _ego_samples(rec, frame_us, pose_us)
    qw, qx, qy, qz = quaternion_from_yaw(eg["yaw"])
    c, s = np.cos(eg["yaw"]), np.sin(eg["yaw"])
    rx = ox + eg["x"] - EGO_REAR_AXLE_TO_CENTER_M * c
    ry = oy + eg["y"] - EGO_REAR_AXLE_TO_CENTER_M * s
    t_s = (pose_us - t0) / 1e6
    gvx, gvy = np.gradient(rx, t_s), np.gradient(ry, t_s)
    gax, gay = np.gradient(gvx, t_s), np.gradient(gvy, t_s)
    zeros = np.zeros(n_pose)
    ego_pose = pa.table({
        "token": _col(pose_tok), "timestamp": pose_us, "x": rx, "y": ry,
        "z": np.full(n_pose, alt), "qw": qw, "qx": qx, "qy": qy, "qz": qz,
        "vx": c * gvx + s * gvy, "vy": -s * gvx + c * gvy, "vz": zeros,
        "acceleration_x": c * gax + s * gay, "acceleration_y": -s * gax + c * gay, "acceleration_z": zeros,
        "angular_rate_x": zeros, "angular_rate_y": zeros, "angular_rate_z": np.gradient(np.unwrap(eg["yaw"]), t_s),
        "epsg": np.full(n_pose, spec.location.epsg, dtype=np.int64), "log_token": log_col,
    })

    # ---- scenes: ~20 s each, at least 5 per log (the devkit drops the first and last two)
    scene_frames = max(1, int(round(min(SCENE_S, spec.duration_s / 5) / rec.dt_s)))
    scene_of = np.arange(n) // scene_frames
    n_scene = int(scene_of[-1]) + 1
    scene_tok = _tokens(spec, "scene", n_scene)
    ego_rb = net.roadblock[rec.ego["obj"]]
    goal_pose, route = [], []
    for i in range(n_scene):
        start = i * scene_frames
        end = min((i + 1) * scene_frames, n) - 1
        goal_us = lidar_us[end] + int(GOAL_AHEAD_S * 1e6)
        goal_pose.append(min(int(np.searchsorted(pose_us, goal_us)), n_pose - 1))
        goal_frame = min(int(np.searchsorted(frame_us, pose_us[goal_pose[-1]])), n)
        rbs = ego_rb[start:goal_frame + 1]
        keep = np.concatenate([[True], rbs[1:] != rbs[:-1]])
        route.append(" ".join(str(int(r)) for r in rbs[keep]))
    scene = pa.table({
        "token": _col(scene_tok), "log_token": _col(np.repeat(log_tok, n_scene, axis=0)),
        "name": [f"scene-{i:04d}" for i in range(n_scene)],
        "goal_ego_pose_token": _col(pose_tok[goal_pose]), "roadblock_ids": route,
    })

    # ---- lidar_pc: a prev/next chain in time order, linked to the nearest ego pose
    nearest = np.clip(np.searchsorted(pose_us, lidar_us), 1, n_pose - 1)
    nearest -= (lidar_us - pose_us[nearest - 1]) < (pose_us[nearest] - lidar_us)
    pc_hex = hex_tokens(pc_tok)
    has_prev = np.arange(n) > 0
    has_next = np.arange(n) < n - 1
    lidar_pc = pa.table({
        "token": _col(pc_tok),
        "next_token": _col(np.roll(pc_tok, -1, axis=0), has_next),
        "prev_token": _col(np.roll(pc_tok, 1, axis=0), has_prev),
        "ego_pose_token": _col(pose_tok[nearest]),
        "lidar_token": _col(np.repeat(lidar_tok, n, axis=0)),
        "scene_token": _col(scene_tok[scene_of]),
        "filename": [f"{spec.log_name}/{LIDAR_CHANNEL}/{h}.pcd" for h in pc_hex],
        "timestamp": lidar_us,
    })

    # ---- tracks: an object's run of consecutive frames in range; noise may break a run
    order = np.lexsort((rec.frame, rec.actor))
    actor, frame = rec.actor[order], rec.frame[order]
    new = np.ones(len(order), bool)
    new[1:] = (actor[1:] != actor[:-1]) | (frame[1:] != frame[:-1] + 1)
    if spec.noise:
        new |= rng.random(len(order)) < spec.track_break_per_s * rec.dt_s
    track_of_sorted = np.cumsum(new) - 1
    n_track = int(track_of_sorted[-1]) + 1 if len(order) else 0
    track_actor = actor[new]
    cat, length, width, height = _actor_attributes(rec, track_actor)
    track_tok = _tokens(spec, "track", n_track)
    cat_index = {name: i for i, name in enumerate(CATEGORIES)}
    track = pa.table({
        "token": _col(track_tok),
        "category_token": _col(cat_tok[np.array([cat_index[c] for c in cat], dtype=np.int64)]),
        "width": width, "length": length, "height": height,
    })
    # boxes stored by (frame, track); chains along each track
    track_row = np.empty(len(order), np.int64)
    track_row[order] = track_of_sorted
    box_order = np.lexsort((track_row, rec.frame))
    pos_in_box_table = np.empty(len(order), np.int64)
    pos_in_box_table[box_order] = np.arange(len(order))
    box_tok = _tokens(spec, "lidar_box", len(order))
    # in track-sorted order: neighbour rows in the same track are prev/next
    sorted_pos = pos_in_box_table[order]
    prev_pos = np.roll(sorted_pos, 1)
    next_pos = np.roll(sorted_pos, -1)
    has_prev_s = ~new
    has_next_s = np.concatenate([~new[1:], [False]])
    prev_tok = np.zeros((len(order), 8), np.uint8)
    next_tok = np.zeros((len(order), 8), np.uint8)
    prev_valid = np.zeros(len(order), bool)
    next_valid = np.zeros(len(order), bool)
    prev_tok[sorted_pos] = box_tok[prev_pos]
    next_tok[sorted_pos] = box_tok[next_pos]
    prev_valid[sorted_pos] = has_prev_s
    next_valid[sorted_pos] = has_next_s
    b = box_order  # recording row of each DB row
    t_rows = track_row[b]
    bl, bw, bh = length[t_rows], width[t_rows], height[t_rows]
    bx, by, byaw, bvx, bvy = rec.x[b] + ox, rec.y[b] + oy, rec.yaw[b], rec.vx[b], rec.vy[b]
    confidence = rng.uniform(0.55, 0.95, n_track)[t_rows]
    if spec.noise:  # perception-like noise on what the detector reports, never on the truth
        m = len(b)
        bx, by = bx + rng.normal(0, 0.08, m), by + rng.normal(0, 0.08, m)
        byaw = wrap_angle(byaw + rng.normal(0, 0.02, m))
        bvx, bvy = bvx + rng.normal(0, 0.2, m), bvy + rng.normal(0, 0.2, m)
        bl, bw, bh = bl * rng.normal(1, 0.02, m), bw * rng.normal(1, 0.02, m), bh * rng.normal(1, 0.02, m)
        confidence = np.clip(confidence + rng.normal(0, 0.03, m), 0.3, 1.0)
    lidar_box = pa.table({
        "token": _col(box_tok), "lidar_pc_token": _col(pc_tok[rec.frame[b]]),
        "track_token": _col(track_tok[t_rows]), "next_token": _col(next_tok, next_valid),
        "prev_token": _col(prev_tok, prev_valid),
        "x": bx, "y": by, "z": alt + bh / 2, "width": bw, "length": bl, "height": bh,
        "vx": bvx, "vy": bvy, "vz": np.zeros(len(b)), "yaw": byaw, "confidence": confidence,
    })

    # ---- scenario tags from the ego's state, with the lead's track where there is one
    e = rec.ego
    ego = EgoFrames(
        speed=e["v"][:n], obj_is_connector=net.is_connector[e["obj"][:n]], control=net.control[e["obj"][:n]],
        movement=net.movement[e["obj"][:n]], obj=e["obj"][:n], in_two_lanes=e["other_lane"][:n] >= 0,
        lc_left=e["lc_left"][:n], leader=e["leader"][:n], leader_gap=e["gap"][:n],
        leader_length=e["leader_length"][:n], leader_is_bike=e["leader_is_bike"][:n],
        to_stop_line=e["to_stop_line"][:n], next_red=e["next_red"][:n],
        vehicles_near=e["vehicles_near"][:n], pedestrians_near=e["pedestrians_near"][:n],
    )
    key_of_box = rec.actor * (n + 1) + rec.frame  # (actor, frame) -> recording row
    key_sorted = np.argsort(key_of_box)
    tag_frames, tag_types, tag_agents = [], [], []
    for frames, tag, agents in scenario_tags(ego):
        tag_frames.append(frames)
        tag_types += [tag] * len(frames)
        tag_agents.append(agents)
    tag_frame = np.concatenate(tag_frames) if tag_frames else np.zeros(0, np.int64)
    tag_agent = np.concatenate(tag_agents) if tag_agents else np.zeros(0, np.int64)
    q = tag_agent * (n + 1) + tag_frame
    pos = np.clip(np.searchsorted(key_of_box[key_sorted], q), 0, max(len(key_sorted) - 1, 0))
    seen = (tag_agent >= 0) & (len(key_sorted) > 0)
    if len(key_sorted):
        seen &= key_of_box[key_sorted[pos]] == q
    agent_track = track_tok[track_row[key_sorted[pos]]] if len(key_sorted) else np.zeros((len(q), 8), np.uint8)
    scenario_tag = pa.table({
        "token": _col(_tokens(spec, "scenario_tag", len(tag_frame))),
        "lidar_pc_token": _col(pc_tok[tag_frame]), "type": tag_types,
        "agent_track_token": _col(agent_track, seen),
    })

    # ---- traffic lights of the intersection ahead
    l_frame, l_conn, l_status = rec.lights
    text = np.array(STATUS_TEXT)[l_status]
    if spec.noise:  # the real statuses are inferred from traffic and sometimes unknown
        text = np.where(rng.random(len(text)) < 0.03, "unknown", text)
    traffic_light_status = pa.table({
        "token": _col(_tokens(spec, "traffic_light_status", len(l_frame))),
        "lidar_pc_token": _col(pc_tok[l_frame]), "lane_connector_id": l_conn, "status": text.tolist(),
    })

    start = datetime.fromtimestamp(t0 / 1e6, tz=timezone.utc)
    tables = {
        "log": pa.table({
            "token": _col(log_tok), "vehicle_name": [spec.vehicle_name], "date": [start.strftime("%Y-%m-%d")],
            "timestamp": [t0], "logfile": [spec.log_name], "location": [spec.location.log_location],
            "map_version": [spec.location.map_name],
        }),
        "ego_pose": ego_pose,
        "lidar": pa.table({
            "token": _col(lidar_tok), "log_token": _col(log_tok), "channel": [LIDAR_CHANNEL],
            "model": ["MergedPointCloud"],
            "translation": pa.array([calibration.dump_translation(LIDAR_TRANSLATION)], pa.binary()),
            "rotation": pa.array([calibration.dump_rotation((1.0, 0.0, 0.0, 0.0))], pa.binary()),
        }),
        "camera": _cameras(spec, log_tok),
        "scene": scene,
        "lidar_pc": lidar_pc,
        "category": pa.table({
            "token": _col(cat_tok), "name": list(CATEGORIES),
            "description": [CATEGORY_DESCRIPTIONS[c] for c in CATEGORIES],
        }),
        "track": track,
        "lidar_box": lidar_box,
        "scenario_tag": scenario_tag,
        "traffic_light_status": traffic_light_status,
    }
    write_log_db(db_path, tables)

    ground_truth.write_sidecars(db_path, rec, lidar_us, pc_tok, box_tok[np.argsort(box_order)],
                                track_tok[track_row], t0)
    ego_lc = sum(1 for lc in rec.lane_changes if lc.vehicle == 0 and lc.start_s >= rec.t_record_s)
    return LogStats(
        log_name=spec.log_name, location=spec.location.map_name, duration_s=n * rec.dt_s,
        lidar_frames=n, boxes=len(b), objects_per_frame=len(b) / max(n, 1), ego_lane_changes=ego_lc,
        other_lane_changes=sum(1 for lc in rec.lane_changes if lc.vehicle != 0 and lc.start_s >= rec.t_record_s),
        db_bytes=db_path.stat().st_size,
    )


def _cameras(spec: LogSpec, log_tok: np.ndarray) -> pa.Table:
    """The 8 camera rows with calibration (no images: synthetic logs carry no sensor blobs)."""
    n = len(CAMERAS)
    yaw = np.radians([0, 180, 90, 60, 120, -90, -60, -120])
    trans = [calibration.dump_translation((1.6 * np.cos(a) + 1.5, 0.9 * np.sin(a), 1.8)) for a in yaw]
    rot = [calibration.dump_rotation(tuple(float(q) for q in quaternion_from_yaw(a))) for a in yaw]
    intrinsic = calibration.dump_intrinsic(((1545.0, 0.0, 960.0), (0.0, 1545.0, 560.0), (0.0, 0.0, 1.0)))
    distortion = calibration.dump_distortion((-0.356, 0.172, -0.00031, 0.00032, -0.0500))
    return pa.table({
        "token": _col(_tokens(spec, "camera", n)), "log_token": _col(np.repeat(log_tok, n, axis=0)),
        "channel": list(CAMERAS), "model": ["synthetic"] * n,
        "translation": pa.array(trans, pa.binary()), "rotation": pa.array(rot, pa.binary()),
        "intrinsic": pa.array([intrinsic] * n, pa.binary()), "distortion": pa.array([distortion] * n, pa.binary()),
        "width": np.full(n, 1920, dtype=np.int64), "height": np.full(n, 1080, dtype=np.int64),
    })
