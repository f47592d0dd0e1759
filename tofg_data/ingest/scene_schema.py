"""The Parquet scene tables, as data: columns, Arrow types, units. SCHEMA.md documents them and
a test keeps the two in step. Every file carries INGEST_FORMAT_VERSION and this schema in its
key-value metadata, so a reader can refuse files it does not understand."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from tofg_data.atomic_files import json_text

INGEST_FORMAT_VERSION = 1
# the map tables' own version, in each map's marker: bumping it re-ingests the maps of an existing
# scenes folder on its next run without redoing its logs (2: drivable_area added)
MAP_TABLES_VERSION = 2
METADATA_VERSION_KEY = b"tofg.ingest_format_version"
METADATA_SCHEMA_KEY = b"tofg.schema"
METADATA_SOURCE_KEY = b"tofg.source_fingerprint"
TOKEN = pa.string()  # 16 lowercase hex characters, as nuPlan prints tokens
ROW_GROUP_ROWS = 128 * 1024  # large enough to scan fast, small enough to skip by statistics


@dataclass(frozen=True)
class SceneColumn:
    name: str
    type: pa.DataType
    unit: str  # "" where there is none
    doc: str
    dictionary: bool = False  # dictionary-encode: only for columns with few distinct values


@dataclass(frozen=True)
class SceneTable:
    name: str
    doc: str
    columns: tuple[SceneColumn, ...]

    @property
    def dictionary_columns(self) -> list[str]:
        return [c.name for c in self.columns if c.dictionary]

    def arrow_schema(self) -> pa.Schema:
        return pa.schema([pa.field(c.name, c.type) for c in self.columns])

    def describe(self) -> str:
        """This table's columns as JSON, for the files' key-value metadata."""
        return json_text({"table": self.name, "columns": [
            {"name": c.name, "type": str(c.type), "unit": c.unit} for c in self.columns]})


def _c(name: str, type_: pa.DataType, unit: str, doc: str, dictionary: bool = False) -> SceneColumn:
    return SceneColumn(name, type_, unit, doc, dictionary)


F64, I64 = pa.float64(), pa.int64()
_POSE = (
    _c("x", F64, "m", "UTM easting of the rear axle"),
    _c("y", F64, "m", "UTM northing of the rear axle"),
    _c("z", F64, "m", "altitude"),
    _c("yaw", F64, "rad", "heading in [-pi, pi), counter-clockwise from east, from the quaternion"),
)

LOGS = SceneTable("logs", "one row per log", (
    _c("token", TOKEN, "", "log.token"),
    _c("log_name", pa.string(), "", "log.logfile, also the DB file stem"),
    _c("vehicle_name", pa.string(), "", "log.vehicle_name"),
    _c("date", pa.string(), "", "log.date"),
    _c("timestamp_us", I64, "us", "log.timestamp (log start, microseconds since the Unix epoch)"),
    _c("log_location", pa.string(), "", "log.location as the file spells it (e.g. las_vegas)"),
    _c("map_name", pa.string(), "", "log.map_version: the map the log drives on"),
    _c("epsg", I64, "", "UTM zone of every x, y of the log"),
    _c("duration_s", F64, "s", "last minus first lidar frame time"),
    _c("frames", I64, "", "lidar frames"),
    _c("source_fingerprint", pa.string(), "", "SHA-256 of the source DB bytes (see SCHEMA.md)"),
))
SCENES = SceneTable("scenes", "one row per nuPlan scene, in name order", (
    _c("token", TOKEN, "", "scene.token"),
    _c("name", pa.string(), "", "scene.name, e.g. scene-0003"),
    _c("start_timestamp_us", I64, "us", "first lidar frame of the scene"),
    _c("end_timestamp_us", I64, "us", "last lidar frame of the scene"),
    _c("frames", I64, "", "lidar frames in the scene"),
    _c("goal_ego_pose_token", TOKEN, "", "scene.goal_ego_pose_token (NULL if none)"),
    _c("goal_x", F64, "m", "goal pose (rear axle)"),
    _c("goal_y", F64, "m", "goal pose (rear axle)"),
    _c("goal_yaw", F64, "rad", "goal heading"),
    _c("roadblock_ids", pa.list_(pa.string()), "", "route: roadblock / roadblock connector ids in order"),
))
FRAMES = SceneTable("frames", "one row per lidar frame (20 Hz) with the ego state of its linked pose", (
    _c("token", TOKEN, "", "lidar_pc.token (the devkit's scenario token)"),
    _c("timestamp_us", I64, "us", "lidar_pc.timestamp: the time of the frame and of its ego state"),
    _c("scene_token", TOKEN, "", "lidar_pc.scene_token", dictionary=True),
    _c("prev_token", TOKEN, "", "previous frame (NULL at the start)"),
    _c("next_token", TOKEN, "", "next frame (NULL at the end)"),
    _c("ego_pose_token", TOKEN, "", "the linked (nearest) ego pose"),
    *_POSE,
    _c("vx", F64, "m/s", "rear-axle velocity, body frame, forward"),
    _c("vy", F64, "m/s", "rear-axle velocity, body frame, left"),
    _c("ax", F64, "m/s^2", "acceleration, body frame, forward"),
    _c("ay", F64, "m/s^2", "acceleration, body frame, left"),
    _c("yaw_rate", F64, "rad/s", "angular_rate_z"),
))
EGO_POSES = SceneTable("ego_poses", "every ego pose (~100 Hz), sorted by time", (
    _c("token", TOKEN, "", "ego_pose.token"),
    _c("timestamp_us", I64, "us", "ego_pose.timestamp"),
    *_POSE,
    _c("qw", F64, "", "orientation quaternion"),
    _c("qx", F64, "", "orientation quaternion"),
    _c("qy", F64, "", "orientation quaternion"),
    _c("qz", F64, "", "orientation quaternion"),
    _c("vx", F64, "m/s", "body frame"),
    _c("vy", F64, "m/s", "body frame"),
    _c("vz", F64, "m/s", "body frame"),
    _c("ax", F64, "m/s^2", "acceleration_x, body frame"),
    _c("ay", F64, "m/s^2", "acceleration_y, body frame"),
    _c("az", F64, "m/s^2", "acceleration_z, body frame"),
    _c("roll_rate", F64, "rad/s", "angular_rate_x"),
    _c("pitch_rate", F64, "rad/s", "angular_rate_y"),
    _c("yaw_rate", F64, "rad/s", "angular_rate_z"),
))
TRACKS = SceneTable("tracks", "one row per track", (
    _c("token", TOKEN, "", "track.token"),
    _c("category", pa.string(), "", "one of the 7 nuPlan category names", dictionary=True),
    _c("width", F64, "m", "track.width"),
    _c("length", F64, "m", "track.length"),
    _c("height", F64, "m", "track.height"),
    _c("first_timestamp_us", I64, "us", "first frame with a box of the track"),
    _c("last_timestamp_us", I64, "us", "last frame with a box of the track"),
    _c("boxes", I64, "", "boxes of the track"),
))
BOXES = SceneTable("boxes", "one row per lidar_box, sorted by time (within a frame: the DB's order)", (
    _c("token", TOKEN, "", "lidar_box.token"),
    _c("frame_token", TOKEN, "", "lidar_box.lidar_pc_token", dictionary=True),
    _c("timestamp_us", I64, "us", "time of the frame"),
    _c("track_token", TOKEN, "", "lidar_box.track_token", dictionary=True),
    _c("category", pa.string(), "", "the track's category name", dictionary=True),
    _c("x", F64, "m", "box centre, UTM easting"),
    _c("y", F64, "m", "box centre, UTM northing"),
    _c("z", F64, "m", "box centre, altitude"),
    _c("length", F64, "m", "along the heading"),
    _c("width", F64, "m", "across the heading"),
    _c("height", F64, "m", ""),
    _c("yaw", F64, "rad", "heading, global frame"),
    _c("vx", F64, "m/s", "velocity, global frame (east)"),
    _c("vy", F64, "m/s", "velocity, global frame (north)"),
    _c("confidence", F64, "", "detector confidence"),
))
TRAFFIC_LIGHTS = SceneTable("traffic_lights", "one row per traffic_light_status, sorted by time (then DB order)", (
    _c("token", TOKEN, "", "traffic_light_status.token"),
    _c("frame_token", TOKEN, "", "traffic_light_status.lidar_pc_token", dictionary=True),
    _c("timestamp_us", I64, "us", "time of the frame"),
    _c("lane_connector_id", I64, "", "lane_connectors.fid of the map", dictionary=True),
    _c("status", pa.string(), "", "green, yellow, red or unknown", dictionary=True),
))
TAGS = SceneTable("tags", "one row per scenario_tag, sorted by time (then DB order)", (
    _c("token", TOKEN, "", "scenario_tag.token"),
    _c("frame_token", TOKEN, "", "scenario_tag.lidar_pc_token", dictionary=True),
    _c("timestamp_us", I64, "us", "time of the frame"),
    _c("type", pa.string(), "", "one of the devkit's scenario types", dictionary=True),
    _c("agent_track_token", TOKEN, "", "scenario_tag.agent_track_token (may be NULL or dangle)", dictionary=True),
))
LOG_TABLES: tuple[SceneTable, ...] = (LOGS, SCENES, FRAMES, EGO_POSES, TRACKS, BOXES, TRAFFIC_LIGHTS, TAGS)

_LANE_LIST = pa.list_(I64)
MAP_LANES = SceneTable("lanes", "lanes and lane connectors of one map (maps/location=<name>/lanes.parquet)", (
    _c("id", I64, "", "lane fid or lane connector fid"),
    _c("is_connector", pa.bool_(), "", "a lane connector (inside an intersection)"),
    _c("roadblock_id", I64, "", "lane_group_fid, or lane_group_connector_fid for connectors"),
    _c("lane_index", I64, "", "0 = leftmost lane of its roadblock; -1 for connectors"),
    _c("left_id", I64, "", "left neighbour lane in the roadblock, -1 if none"),
    _c("right_id", I64, "", "right neighbour lane in the roadblock, -1 if none"),
    _c("successor_ids", _LANE_LIST, "", "lanes / connectors that follow in driving direction"),
    _c("predecessor_ids", _LANE_LIST, "", "lanes / connectors that lead in"),
    _c("intersection_id", I64, "", "connectors: their intersection; -1 for lanes"),
    _c("stop_line_ids", _LANE_LIST, "", "connectors: traffic-light stop lines; empty if no light"),
    _c("speed_limit_mps", F64, "m/s", "NaN where the map has none"),
    _c("width_m", F64, "m", "mean width: polygon area / centerline length"),
    _c("length_m", F64, "m", "centerline length"),
    _c("centerline_wkb", pa.binary(), "m", "baseline path in driving direction, WKB, UTM"),
    _c("polygon_wkb", pa.binary(), "m", "lane / connector polygon, WKB, UTM"),
))
MAP_ROADBLOCKS = SceneTable("roadblocks", "roadblocks and roadblock connectors of one map", (
    _c("id", I64, "", "lane_groups_polygons.fid or lane_group_connectors.fid"),
    _c("is_connector", pa.bool_(), "", "a roadblock connector"),
    _c("intersection_id", I64, "", "-1 for roadblocks"),
    _c("lane_ids", _LANE_LIST, "", "its lanes by lane_index (connectors: its lane connectors)"),
    _c("successor_ids", _LANE_LIST, "", "roadblocks / roadblock connectors that follow"),
    _c("polygon_wkb", pa.binary(), "m", "WKB, UTM"),
))
# the devkit's DRIVABLE_AREA layers (map_api.py ``_initialize_drivable_area``): layer value -> gpkg layer
DRIVABLE_AREA_LAYERS = {"road_segment": "road_segments", "intersection": "intersections",
                        "generic_drivable_area": "generic_drivable_areas", "carpark_area": "carpark_areas"}
MAP_DRIVABLE_AREA = SceneTable("drivable_area", "the polygons whose union is the devkit's DRIVABLE_AREA (lanes are not part of it)", (
    _c("layer", pa.string(), "", "road_segment / intersection / generic_drivable_area / carpark_area", dictionary=True),
    _c("id", I64, "", "the polygon's fid in its layer"),
    _c("polygon_wkb", pa.binary(), "m", "WKB, UTM"),
))
MAP_TABLES: tuple[SceneTable, ...] = (MAP_LANES, MAP_ROADBLOCKS, MAP_DRIVABLE_AREA)
