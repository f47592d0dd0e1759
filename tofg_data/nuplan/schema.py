"""The nuPlan v1.1 log database schema, as data.

One definition serves the reader (what to validate) and the writer (the DDL of a synthetic log).
Column order and types follow the devkit's ORM classes (``nuplan/database/nuplan_db_orm/*.py``);
the DDL spelling is what SQLAlchemy emits for SQLite (docs/NUPLAN_FORMAT.md §1.4).
"""

from __future__ import annotations

from dataclasses import dataclass

TOKEN_BYTES = 8
LIDAR_CHANNEL = "MergedPointCloud"
LIDAR_PERIOD_US = 50_000  # lidar_pc is 20 Hz; the devkit assumes it rather than reading it

# sql types as the ORM declares them; SQLite affinity makes BLOB(8)/BLOB and FLOAT/REAL equivalent
TOKEN = "BLOB"
INT = "INTEGER"
FLOAT = "FLOAT"
TEXT = "TEXT"
PICKLE = "BLOB"


def _varchar(n: int) -> str:
    return f"VARCHAR({n})"


@dataclass(frozen=True)
class Column:
    """One column: its SQL type, whether it may be NULL, and the table it references."""

    name: str
    sql_type: str
    nullable: bool = True
    references: str | None = None  # "table.column" for foreign keys
    is_token: bool = False  # an 8-byte token blob (exposed as 16 hex chars)
    is_pickle: bool = False  # a pickled calibration blob


@dataclass(frozen=True)
class Table:
    name: str
    columns: tuple[Column, ...]
    primary_key: str = "token"

    @property
    def column_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)

    def column(self, name: str) -> Column:
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(f"{self.name} has no column {name}")

    def ddl(self) -> str:
        """The CREATE TABLE statement SQLAlchemy would emit for this ORM class."""
        parts = []
        for c in self.columns:
            not_null = " NOT NULL" if not c.nullable else ""
            parts.append(f"\t{c.name} {c.sql_type}{not_null}")
        parts.append(f"\tPRIMARY KEY ({self.primary_key})")
        for c in self.columns:
            if c.references:
                ref_table, ref_col = c.references.split(".")
                parts.append(f"\tFOREIGN KEY({c.name}) REFERENCES {ref_table} ({ref_col})")
        return f"CREATE TABLE {self.name} (\n" + ", \n".join(parts) + "\n)"


def _token(name: str, nullable: bool = True, references: str | None = None) -> Column:
    return Column(name, TOKEN, nullable=nullable, references=references, is_token=True)


def _pk() -> Column:
    return _token("token", nullable=False)


def _floats(*names: str) -> tuple[Column, ...]:
    return tuple(Column(n, FLOAT) for n in names)


LOG = Table(
    "log",
    (
        _pk(),
        Column("vehicle_name", _varchar(64)),
        Column("date", _varchar(64)),
        Column("timestamp", INT),
        Column("logfile", _varchar(64)),
        Column("location", _varchar(64)),
        Column("map_version", _varchar(64)),
    ),
)

EGO_POSE = Table(
    "ego_pose",
    (
        _pk(),
        Column("timestamp", INT),
        *_floats("x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz"),
        *_floats("acceleration_x", "acceleration_y", "acceleration_z"),
        *_floats("angular_rate_x", "angular_rate_y", "angular_rate_z"),
        Column("epsg", INT),
        _token("log_token", nullable=False, references="log.token"),
    ),
)

LIDAR = Table(
    "lidar",
    (
        _pk(),
        _token("log_token", nullable=False, references="log.token"),
        Column("channel", _varchar(64)),
        Column("model", _varchar(64)),
        Column("translation", PICKLE, is_pickle=True),
        Column("rotation", PICKLE, is_pickle=True),
    ),
)

CAMERA = Table(
    "camera",
    (
        _pk(),
        _token("log_token", nullable=False, references="log.token"),
        Column("channel", _varchar(64)),
        Column("model", _varchar(64)),
        Column("translation", PICKLE, is_pickle=True),
        Column("rotation", PICKLE, is_pickle=True),
        Column("intrinsic", PICKLE, is_pickle=True),
        Column("distortion", PICKLE, is_pickle=True),
        Column("width", INT),
        Column("height", INT),
    ),
)

SCENE = Table(
    "scene",
    (
        _pk(),
        _token("log_token", nullable=False, references="log.token"),
        Column("name", TEXT),
        _token("goal_ego_pose_token", references="ego_pose.token"),
        Column("roadblock_ids", TEXT),
    ),
)

LIDAR_PC = Table(
    "lidar_pc",
    (
        _pk(),
        _token("next_token", references="lidar_pc.token"),
        _token("prev_token", references="lidar_pc.token"),
        _token("ego_pose_token", nullable=False, references="ego_pose.token"),
        _token("lidar_token", nullable=False, references="lidar.token"),
        _token("scene_token", nullable=False, references="scene.token"),
        Column("filename", _varchar(128)),
        Column("timestamp", INT),
    ),
)

IMAGE = Table(
    "image",
    (
        _pk(),
        _token("next_token", references="image.token"),
        _token("prev_token", references="image.token"),
        _token("ego_pose_token", nullable=False, references="ego_pose.token"),
        _token("camera_token", nullable=False, references="camera.token"),
        Column("filename_jpg", _varchar(128)),
        Column("timestamp", INT),
    ),
)

CATEGORY = Table(
    "category",
    (_pk(), Column("name", _varchar(64)), Column("description", TEXT)),
)

TRACK = Table(
    "track",
    (
        _pk(),
        _token("category_token", nullable=False, references="category.token"),
        *_floats("width", "length", "height"),
    ),
)

LIDAR_BOX = Table(
    "lidar_box",
    (
        _pk(),
        _token("lidar_pc_token", nullable=False, references="lidar_pc.token"),
        _token("track_token", references="track.token"),
        _token("next_token", references="lidar_box.token"),
        _token("prev_token", references="lidar_box.token"),
        *_floats("x", "y", "z", "width", "length", "height", "vx", "vy", "vz", "yaw", "confidence"),
    ),
)

SCENARIO_TAG = Table(
    "scenario_tag",
    (
        _pk(),
        _token("lidar_pc_token", nullable=False, references="lidar_pc.token"),
        Column("type", TEXT),
        _token("agent_track_token", references="track.token"),
    ),
)

TRAFFIC_LIGHT_STATUS = Table(
    "traffic_light_status",
    (
        _pk(),
        _token("lidar_pc_token", nullable=False, references="lidar_pc.token"),
        Column("lane_connector_id", INT),
        Column("status", _varchar(8)),
    ),
)

# creation order: referenced tables first (FKs are declared, never enforced)
TABLES: tuple[Table, ...] = (
    LOG,
    EGO_POSE,
    LIDAR,
    CAMERA,
    SCENE,
    LIDAR_PC,
    IMAGE,
    CATEGORY,
    TRACK,
    LIDAR_BOX,
    SCENARIO_TAG,
    TRAFFIC_LIGHT_STATUS,
)
TABLES_BY_NAME: dict[str, Table] = {t.name: t for t in TABLES}

# the 7 category names (docs/nuplan_schema.md); any other name makes the devkit raise
CATEGORIES: tuple[str, ...] = (
    "vehicle",
    "bicycle",
    "pedestrian",
    "traffic_cone",
    "barrier",
    "czone_sign",
    "generic_object",
)
AGENT_CATEGORIES = frozenset({"vehicle", "bicycle", "pedestrian"})

# traffic_light_status.status text, matched case-sensitively by the devkit
TRAFFIC_LIGHT_STATUSES: tuple[str, ...] = ("green", "yellow", "red", "unknown")

# the 73 scenario tag types of the devkit's scenario mapping (docs/NUPLAN_FORMAT.md §3.6)
SCENARIO_TAG_TYPES: tuple[str, ...] = (
    "accelerating_at_crosswalk", "accelerating_at_stop_sign",
    "accelerating_at_stop_sign_no_crosswalk", "accelerating_at_traffic_light",
    "accelerating_at_traffic_light_with_lead", "accelerating_at_traffic_light_without_lead",
    "behind_bike", "behind_long_vehicle", "behind_pedestrian_on_driveable",
    "behind_pedestrian_on_pickup_dropoff", "changing_lane", "changing_lane_to_left",
    "changing_lane_to_right", "changing_lane_with_lead", "changing_lane_with_trail",
    "crossed_by_bike", "crossed_by_vehicle", "following_lane_with_lead",
    "following_lane_with_slow_lead", "following_lane_without_lead", "high_lateral_acceleration",
    "high_magnitude_jerk", "high_magnitude_speed", "low_magnitude_speed", "medium_magnitude_speed",
    "near_barrier_on_driveable", "near_construction_zone_sign", "near_high_speed_vehicle",
    "near_long_vehicle", "near_multiple_bikes", "near_multiple_pedestrians",
    "near_multiple_vehicles", "near_pedestrian_at_pickup_dropoff", "near_pedestrian_on_crosswalk",
    "near_pedestrian_on_crosswalk_with_ego", "near_trafficcone_on_driveable",
    "on_all_way_stop_intersection", "on_carpark", "on_intersection", "on_pickup_dropoff",
    "on_stopline_crosswalk", "on_stopline_stop_sign", "on_stopline_traffic_light",
    "on_traffic_light_intersection", "starting_high_speed_turn", "starting_left_turn",
    "starting_low_speed_turn", "starting_protected_cross_turn",
    "starting_protected_noncross_turn", "starting_right_turn",
    "starting_straight_stop_sign_intersection_traversal",
    "starting_straight_traffic_light_intersection_traversal", "starting_u_turn",
    "starting_unprotected_cross_turn", "starting_unprotected_noncross_turn", "stationary",
    "stationary_at_crosswalk", "stationary_at_traffic_light_with_lead",
    "stationary_at_traffic_light_without_lead", "stationary_in_traffic", "stopping_at_crosswalk",
    "stopping_at_stop_sign_no_crosswalk", "stopping_at_stop_sign_with_lead",
    "stopping_at_stop_sign_without_lead", "stopping_at_traffic_light_with_lead",
    "stopping_at_traffic_light_without_lead", "stopping_with_lead", "traversing_crosswalk",
    "traversing_intersection", "traversing_narrow_lane", "traversing_pickup_dropoff",
    "traversing_traffic_light_intersection", "waiting_for_pedestrian_to_cross",
)
