"""Turn a Recording into nuPlan's 12 log tables, and write the DB and its ground truth.

Times: lidar frames every 50,000 us with a few hundred us of jitter (as real logs show), ego
poses every ~10,000 us interpolated from the simulation, so ``ego_pose.timestamp`` never equals
a lidar timestamp, as in real files. Boxes are stored by (frame, track); a track is an object's
run of consecutive frames in range, as a tracker would report it.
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
from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M
from tofg_data.synth import ground_truth
from tofg_data.synth.city import City
from tofg_data.synth.network import Network
from tofg_data.synth.recorder import PED_BASE, STATIC_BASE, LogSpec, Recording
from tofg_data.synth.signals import STATUS_TEXT
from tofg_data.synth.tags import EgoFrames, scenario_tags
from tofg_data.synth.tokens import hex_tokens, make_tokens, name_key, token_array
from tofg_data.synth.traffic import BICYCLE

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
    """What one written log holds: for the synth summary and the benchmark."""

    log_name: str
    location: str
    duration_s: float
    lidar_frames: int
    boxes: int
    objects_per_frame: float
    db_bytes: int


@dataclass(frozen=True)
class _Tokens:
    log: np.ndarray
    lidar: np.ndarray
    category: np.ndarray
    ego_pose: np.ndarray
    lidar_pc: np.ndarray


def _tokens(spec: LogSpec, table: str, n: int) -> np.ndarray:
    return make_tokens(name_key(spec.log_name, table), n)


def _repeat(token: np.ndarray, n: int) -> pa.Array:
    return token_array(np.repeat(token, n, axis=0))


def write_log(spec: LogSpec, city: City, net: Network, rec: Recording, db_path: Path) -> LogStats:
    """Write ``db_path`` and its ground-truth sidecars from one recording."""
    rng = np.random.default_rng([spec.seed, 7])  # timing jitter and perception noise
    n = rec.n_frames
    t0 = spec.start_timestamp_us
    # one frame time more than lidar frames: the ego's last state, to interpolate poses up to it
    frame_us = t0 + np.arange(n + 1, dtype=np.int64) * LIDAR_PERIOD_US + rng.integers(-150, 151, n + 1)
    frame_us[0] = t0
    pose_us = np.arange(t0 + 3_000, frame_us[-1], EGO_POSE_PERIOD_US, dtype=np.int64)
    pose_us += rng.integers(-40, 41, len(pose_us))
    tok = _Tokens(
        log=_tokens(spec, "log", 1), lidar=_tokens(spec, "lidar", 1),
        category=make_tokens(name_key("category"), len(CATEGORIES)),  # one taxonomy for every log
        ego_pose=_tokens(spec, "ego_pose", len(pose_us)), lidar_pc=_tokens(spec, "lidar_pc", n),
    )
    track_of_row, n_tracks = _cut_tracks(rec, spec, rng)
    order = np.lexsort((track_of_row, rec.frame))  # DB row order: by frame, then track
    rec, track_of_row = rec.reordered(order), track_of_row[order]
    track_tok = _tokens(spec, "track", n_tracks)
    box_tok = _tokens(spec, "lidar_box", len(rec.frame))
    tables = {
        **_fixed_tables(spec, tok),
        "ego_pose": _ego_pose_table(spec, city, rec, frame_us, pose_us, tok),
        **_scene_and_lidar_pc_tables(spec, net, rec, frame_us, pose_us, tok),
        **_track_and_box_tables(spec, city, rec, track_of_row, n_tracks, track_tok, box_tok, tok, rng),
        "scenario_tag": _scenario_tag_table(spec, net, rec, track_tok[track_of_row], tok),
        "traffic_light_status": _traffic_light_table(spec, rec, tok, rng),
    }
    write_log_db(db_path, tables)
    ground_truth.write_sidecars(db_path, rec, frame_us[:n], tok.lidar_pc, box_tok, track_tok[track_of_row], t0)
    return LogStats(
        log_name=spec.log_name, location=spec.location.map_name, duration_s=n * rec.dt_s, lidar_frames=n,
        boxes=len(rec.frame), objects_per_frame=len(rec.frame) / max(n, 1), db_bytes=db_path.stat().st_size,
    )


def _fixed_tables(spec: LogSpec, tok: _Tokens) -> dict[str, pa.Table]:
    """log, lidar, camera and category: one row each, or a handful."""
    start = datetime.fromtimestamp(spec.start_timestamp_us / 1e6, tz=timezone.utc)
    n_cam = len(CAMERAS)
    yaw = np.radians([0, 180, 90, 60, 120, -90, -60, -120])
    intrinsic = calibration.dump_intrinsic(((1545.0, 0.0, 960.0), (0.0, 1545.0, 560.0), (0.0, 0.0, 1.0)))
    distortion = calibration.dump_distortion((-0.356, 0.172, -0.00031, 0.00032, -0.0500))
    return {
        "log": pa.table({
            "token": token_array(tok.log), "vehicle_name": [spec.vehicle_name], "date": [f"{start:%Y-%m-%d}"],
            "timestamp": [spec.start_timestamp_us], "logfile": [spec.log_name],
            "location": [spec.location.log_location], "map_version": [spec.location.map_name],
        }),
        "lidar": pa.table({
            "token": token_array(tok.lidar), "log_token": token_array(tok.log), "channel": [LIDAR_CHANNEL],
            "model": [LIDAR_CHANNEL],
            "translation": pa.array([calibration.dump_translation(LIDAR_TRANSLATION)], pa.binary()),
            "rotation": pa.array([calibration.dump_rotation((1.0, 0.0, 0.0, 0.0))], pa.binary()),
        }),
        # calibration only: synthetic logs carry no images
        "camera": pa.table({
            "token": token_array(_tokens(spec, "camera", n_cam)), "log_token": _repeat(tok.log, n_cam),
            "channel": list(CAMERAS), "model": ["synthetic"] * n_cam,
            "translation": pa.array([calibration.dump_translation((1.6 * np.cos(a) + 1.5, 0.9 * np.sin(a), 1.8))
                                     for a in yaw], pa.binary()),
            "rotation": pa.array([calibration.dump_rotation(tuple(float(q) for q in quaternion_from_yaw(a)))
                                  for a in yaw], pa.binary()),
            "intrinsic": pa.array([intrinsic] * n_cam, pa.binary()),
            "distortion": pa.array([distortion] * n_cam, pa.binary()),
            "width": np.full(n_cam, 1920, dtype=np.int64), "height": np.full(n_cam, 1080, dtype=np.int64),
        }),
        "category": pa.table({
            "token": token_array(tok.category), "name": list(CATEGORIES),
            "description": [CATEGORY_DESCRIPTIONS[c] for c in CATEGORIES],
        }),
    }


def _ego_pose_table(spec: LogSpec, city: City, rec: Recording, frame_us: np.ndarray, pose_us: np.ndarray,
                    tok: _Tokens) -> pa.Table:
    """The rear axle at each pose time, with the body-frame velocity and acceleration of that
    point (differentiated from its path, so a turning car's rear axle has the small lateral
    velocity its geometry implies)."""
    e = rec.ego
    # box centre and heading between simulation frames: cubic Hermite in position with the
    # simulated velocities, linear in heading
    k = np.clip(np.searchsorted(frame_us, pose_us, side="right") - 1, 0, len(frame_us) - 2)
    span = (frame_us[k + 1] - frame_us[k]).astype(float)
    u = (pose_us - frame_us[k]) / span
    dt = span / 1e6
    vx, vy = e["v"] * np.cos(e["yaw"]), e["v"] * np.sin(e["yaw"])
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    cx = h00 * e["x"][k] + h10 * dt * vx[k] + h01 * e["x"][k + 1] + h11 * dt * vx[k + 1]
    cy = h00 * e["y"][k] + h10 * dt * vy[k] + h01 * e["y"][k + 1] + h11 * dt * vy[k + 1]
    yaw = wrap_angle(e["yaw"][k] + u * wrap_angle(e["yaw"][k + 1] - e["yaw"][k]))
    ox, oy = city.origin_utm
    c, s = np.cos(yaw), np.sin(yaw)
    rx = ox + cx - EGO_REAR_AXLE_TO_CENTER_M * c
    ry = oy + cy - EGO_REAR_AXLE_TO_CENTER_M * s
    t_s = (pose_us - spec.start_timestamp_us) / 1e6
    gvx, gvy = np.gradient(rx, t_s), np.gradient(ry, t_s)
    gax, gay = np.gradient(gvx, t_s), np.gradient(gvy, t_s)
    qw, qx, qy, qz = quaternion_from_yaw(yaw)
    n = len(pose_us)
    zeros = np.zeros(n)
    return pa.table({
        "token": token_array(tok.ego_pose), "timestamp": pose_us, "x": rx, "y": ry,
        "z": np.full(n, spec.location.altitude_m), "qw": qw, "qx": qx, "qy": qy, "qz": qz,
        "vx": c * gvx + s * gvy, "vy": -s * gvx + c * gvy, "vz": zeros,
        "acceleration_x": c * gax + s * gay, "acceleration_y": -s * gax + c * gay, "acceleration_z": zeros,
        "angular_rate_x": zeros, "angular_rate_y": zeros, "angular_rate_z": np.gradient(np.unwrap(yaw), t_s),
        "epsg": np.full(n, spec.location.epsg, dtype=np.int64), "log_token": _repeat(tok.log, n),
    })


def _scene_and_lidar_pc_tables(spec: LogSpec, net: Network, rec: Recording, frame_us: np.ndarray,
                               pose_us: np.ndarray, tok: _Tokens) -> dict[str, pa.Table]:
    """Scenes of ~20 s (at least 5 per log: the devkit drops the first and last two), each with a
    goal pose GOAL_AHEAD_S past its end and the ego's roadblocks up to there as its route; and
    the lidar_pc chain, each frame linked to its nearest ego pose."""
    n = rec.n_frames
    lidar_us = frame_us[:n]
    scene_frames = max(1, int(round(min(SCENE_S, spec.duration_s / 5) / rec.dt_s)))
    scene_of = np.arange(n) // scene_frames
    n_scene = int(scene_of[-1]) + 1
    scene_tok = _tokens(spec, "scene", n_scene)
    ego_rb = net.roadblock[rec.ego["obj"]]
    ends = np.minimum((np.arange(n_scene) + 1) * scene_frames, n) - 1
    goal = np.minimum(np.searchsorted(pose_us, lidar_us[ends] + int(GOAL_AHEAD_S * 1e6)), len(pose_us) - 1)
    goal_frame = np.minimum(np.searchsorted(frame_us, pose_us[goal]), n)
    routes = []
    for i in range(n_scene):
        rbs = ego_rb[i * scene_frames:goal_frame[i] + 1]
        routes.append(" ".join(str(int(r)) for r in rbs[np.concatenate([[True], rbs[1:] != rbs[:-1]])]))
    nearest = np.clip(np.searchsorted(pose_us, lidar_us), 1, len(pose_us) - 1)
    nearest -= (lidar_us - pose_us[nearest - 1]) < (pose_us[nearest] - lidar_us)
    frames = np.arange(n)
    pc = tok.lidar_pc
    return {
        "scene": pa.table({
            "token": token_array(scene_tok), "log_token": _repeat(tok.log, n_scene),
            "name": [f"scene-{i:04d}" for i in range(n_scene)],
            "goal_ego_pose_token": token_array(tok.ego_pose[goal]), "roadblock_ids": routes,
        }),
        "lidar_pc": pa.table({
            "token": token_array(pc), "next_token": token_array(np.roll(pc, -1, axis=0), frames < n - 1),
            "prev_token": token_array(np.roll(pc, 1, axis=0), frames > 0),
            "ego_pose_token": token_array(tok.ego_pose[nearest]), "lidar_token": _repeat(tok.lidar, n),
            "scene_token": token_array(scene_tok[scene_of]),
            "filename": [f"{spec.log_name}/{LIDAR_CHANNEL}/{h}.pcd" for h in hex_tokens(pc)],
            "timestamp": lidar_us,
        }),
    }


def _cut_tracks(rec: Recording, spec: LogSpec, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Track index of every box row: a new track where an object re-enters range, or, with
    noise, where the tracker loses it. Tracks are numbered by (actor, first frame)."""
    order = np.lexsort((rec.frame, rec.actor))
    actor, frame = rec.actor[order], rec.frame[order]
    new = np.ones(len(order), bool)
    new[1:] = (actor[1:] != actor[:-1]) | (frame[1:] != frame[:-1] + 1)
    if spec.noise:
        new |= rng.random(len(order)) < spec.track_break_per_s * rec.dt_s
    track = np.empty(len(order), np.int64)
    track[order] = np.cumsum(new) - 1
    return track, int(new.sum())


def _actor_attributes(rec: Recording, actors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Category index and (length, width, height) of each actor id."""
    sim, peds, static = rec.sim, rec.pedestrians, rec.static
    index = {name: i for i, name in enumerate(CATEGORIES)}
    cat = np.zeros(len(actors), dtype=np.int64)
    dims = np.zeros((len(actors), 3))
    veh = actors < PED_BASE
    ped = (actors >= PED_BASE) & (actors < STATIC_BASE)
    sta = actors >= STATIC_BASE
    v, p, s = actors[veh], actors[ped] - PED_BASE, actors[sta] - STATIC_BASE
    cat[veh] = np.where(sim.category[v] == BICYCLE, index["bicycle"], index["vehicle"])
    cat[ped] = index["pedestrian"]
    cat[sta] = [index[c] for c in static.category[s]]
    dims[veh] = np.column_stack([sim.length[v], sim.width[v], sim.height[v]])
    dims[ped] = np.column_stack([peds.length[p], peds.width[p], peds.height[p]])
    dims[sta] = np.column_stack([static.length[s], static.width[s], static.height[s]])
    return cat, dims


def _track_and_box_tables(spec: LogSpec, city: City, rec: Recording, track_of_row: np.ndarray, n_tracks: int,
                          track_tok: np.ndarray, box_tok: np.ndarray, tok: _Tokens,
                          rng: np.random.Generator) -> dict[str, pa.Table]:
    """track and lidar_box; box rows are already in DB order, chained along their tracks."""
    m = len(rec.frame)
    _, first = np.unique(track_of_row, return_index=True)  # a row of each track, in track order
    cat, dims = _actor_attributes(rec, rec.actor[first])
    # prev/next: neighbours in (track, frame) order that belong to the same track
    by_track = np.lexsort((rec.frame, track_of_row))
    same = track_of_row[by_track][1:] == track_of_row[by_track][:-1]
    prev = np.full(m, -1, dtype=np.int64)
    nxt = np.full(m, -1, dtype=np.int64)
    prev[by_track[1:][same]] = by_track[:-1][same]
    nxt[by_track[:-1][same]] = by_track[1:][same]
    length, width, height = (dims[track_of_row, i] for i in range(3))
    x, y, yaw, vx, vy = rec.x + city.origin_utm[0], rec.y + city.origin_utm[1], rec.yaw, rec.vx, rec.vy
    confidence = rng.uniform(0.55, 0.95, n_tracks)[track_of_row]
    if spec.noise:  # perception-like noise on what the detector reports, never on the truth
        x, y = x + rng.normal(0, 0.08, m), y + rng.normal(0, 0.08, m)
        yaw = wrap_angle(yaw + rng.normal(0, 0.02, m))
        vx, vy = vx + rng.normal(0, 0.2, m), vy + rng.normal(0, 0.2, m)
        length, width, height = (d * rng.normal(1, 0.02, m) for d in (length, width, height))
        confidence = np.clip(confidence + rng.normal(0, 0.03, m), 0.3, 1.0)
    return {
        "track": pa.table({
            "token": token_array(track_tok), "category_token": token_array(tok.category[cat]),
            "width": dims[:, 1], "length": dims[:, 0], "height": dims[:, 2],
        }),
        "lidar_box": pa.table({
            "token": token_array(box_tok), "lidar_pc_token": token_array(tok.lidar_pc[rec.frame]),
            "track_token": token_array(track_tok[track_of_row]),
            "next_token": token_array(box_tok[np.maximum(nxt, 0)], nxt >= 0),
            "prev_token": token_array(box_tok[np.maximum(prev, 0)], prev >= 0),
            "x": x, "y": y, "z": spec.location.altitude_m + height / 2, "width": width, "length": length,
            "height": height, "vx": vx, "vy": vy, "vz": np.zeros(m), "yaw": yaw, "confidence": confidence,
        }),
    }


def _scenario_tag_table(spec: LogSpec, net: Network, rec: Recording, track_tok_of_row: np.ndarray,
                        tok: _Tokens) -> pa.Table:
    """Tags from the ego's state; a tag about the lead names its track where it is in range."""
    n = rec.n_frames
    e = {k: v[:n] for k, v in rec.ego.items()}
    obj = e["obj"]
    frames_, types, agents = [], [], []
    for frames, tag, agent in scenario_tags(EgoFrames(
        speed=e["v"], obj_is_connector=net.is_connector[obj], control=net.control[obj],
        movement=net.movement[obj], obj=obj, in_two_lanes=e["other_lane"] >= 0, lc_left=e["lc_left"],
        leader=e["leader"], leader_gap=e["gap"], leader_length=e["leader_length"],
        leader_is_bike=e["leader_is_bike"], to_stop_line=e["to_stop_line"], next_red=e["next_red"],
        vehicles_near=e["vehicles_near"], pedestrians_near=e["pedestrians_near"],
    )):
        frames_.append(frames)
        types += [tag] * len(frames)
        agents.append(agent)
    frame = np.concatenate(frames_) if frames_ else np.zeros(0, np.int64)
    row = rec.row_of(np.concatenate(agents) if agents else np.zeros(0, np.int64), frame)
    agent_tok = track_tok_of_row[np.maximum(row, 0)] if len(track_tok_of_row) else np.zeros((len(row), 8), np.uint8)
    return pa.table({
        "token": token_array(_tokens(spec, "scenario_tag", len(frame))),
        "lidar_pc_token": token_array(tok.lidar_pc[frame]), "type": pa.array(types, pa.string()),
        "agent_track_token": token_array(agent_tok, row >= 0),
    })


def _traffic_light_table(spec: LogSpec, rec: Recording, tok: _Tokens, rng: np.random.Generator) -> pa.Table:
    frame, connector, status = rec.lights
    text = np.array(STATUS_TEXT)[status]
    if spec.noise:  # real statuses are inferred from traffic, and sometimes unknown
        text = np.where(rng.random(len(text)) < 0.03, "unknown", text)
    return pa.table({
        "token": token_array(_tokens(spec, "traffic_light_status", len(frame))),
        "lidar_pc_token": token_array(tok.lidar_pc[frame]), "lane_connector_id": connector,
        "status": pa.array(text.tolist(), pa.string()),
    })
