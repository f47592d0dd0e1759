"""`tofg-data ingest`: counts, values, idempotence, bad logs, crashes, and Ray."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tofg_cli.data import app
from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S
from tofg_data.ingest.ingest_log import FAILED, OK, SKIPPED, STEPS
from tofg_data.ingest.run import IngestConfig, ingest
from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import map_gpkg_path, read_map

SOURCE_COUNTS = {"frames": "lidar_pc", "ego_poses": "ego_pose", "boxes": "lidar_box", "tracks": "track",
                 "scenes": "scene", "traffic_lights": "traffic_light_status", "tags": "scenario_tag", "logs": "log"}


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _table(out: Path, name: str, log: str | None = None) -> pl.DataFrame:
    files = sorted((out / name).glob(f"location=*/log={log or '*'}/part-0.parquet"))
    return pl.concat([pl.read_parquet(f) for f in files])


@pytest.fixture(scope="module")
def ingested(exact_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("scenes")
    summary = ingest([exact_world.root], exact_world.maps, out)
    return out, summary


def test_every_log_ok_and_row_counts_equal_the_source(ingested, exact_world):
    out, summary = ingested
    assert [o.status for o in summary.outcomes] == [OK] * len(exact_world.logs)
    for path in exact_world.logs:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        for table, source in SOURCE_COUNTS.items():
            expected = con.execute(f"SELECT COUNT(*) FROM {source}").fetchone()[0]
            assert _table(out, table, path.stem).height == expected, table
        con.close()


def test_values_round_trip(ingested, exact_world):
    out, _ = ingested
    path = exact_world.logs[0]
    with LogDB(path) as db:
        boxes, poses, frames = db.boxes(), db.ego_poses(), db.lidar_pcs()
    got = _table(out, "boxes", path.stem).join(boxes, on="token", suffix="_db")
    assert got.height == boxes.height
    for a, b in (("x", "x"), ("y", "y"), ("yaw", "yaw"), ("frame_token", "lidar_pc_token"), ("track_token", "track_token")):
        assert got[a].to_list() == got[f"{b}_db" if a == b else b].to_list()
    f = _table(out, "frames", path.stem)
    assert f["timestamp_us"].to_list() == frames["timestamp_us"].to_list()  # sorted by time, exact
    linked = f.join(poses, left_on="ego_pose_token", right_on="token", suffix="_pose")
    assert np.array_equal(linked["yaw"].to_numpy(), linked["yaw_pose"].to_numpy())
    assert np.array_equal(linked["ax"].to_numpy(), linked["acceleration_x"].to_numpy())
    assert all(len(t) == 16 for t in f["token"].to_list())
    assert f["prev_token"][0] is None and f["next_token"][-1] is None
    scenes = _table(out, "scenes", path.stem)
    assert scenes["roadblock_ids"].dtype == pl.List(pl.Utf8) and scenes["frames"].sum() == f.height


def test_files_carry_format_version_and_schema_and_scan_as_a_dataset(ingested):
    out, _ = ingested
    f = next((out / "boxes").rglob("part-0.parquet"))
    meta = pq.read_schema(f).metadata
    assert meta[S.METADATA_VERSION_KEY] == str(S.INGEST_FORMAT_VERSION).encode()
    assert b'"unit": "m"' in meta[S.METADATA_SCHEMA_KEY]
    scanned = pl.scan_parquet(out / "boxes" / "**" / "*.parquet", hive_partitioning=True) \
        .group_by("location").agg(pl.len()).collect()
    assert set(scanned["location"]) == {"us-nv-las-vegas-strip", "sg-one-north"}


def test_maps_written_once_per_used_location(ingested, exact_world):
    out, _ = ingested
    for name in ("us-nv-las-vegas-strip", "sg-one-north"):
        lanes = pl.read_parquet(out / "maps" / f"location={name}" / "lanes.parquet")
        m = read_map(exact_world.maps, name)
        assert lanes["id"].to_list() == m.lanes.id.tolist()
        row = int(np.flatnonzero(~m.lanes.is_connector)[0])
        assert lanes["successor_ids"][row].to_list() == m.lanes.id[m.lanes.successors(row)].tolist()
    assert not (out / "maps" / "location=us-ma-boston").exists()


def test_a_second_map_of_a_location_is_refused_before_its_logs_are_written(exact_world, noisy_world, tmp_path):
    out = tmp_path / "scenes"
    ingest([exact_world.root], exact_world.maps, out)  # Vegas of seed 3
    summary = ingest([noisy_world.root], noisy_world.maps, out)  # Vegas of seed 4: another city
    (outcome,) = summary.outcomes
    assert summary.failed and outcome.status == FAILED and "another map of us-nv-las-vegas-strip" in outcome.reason
    assert not list(out.rglob(f"log={noisy_world.logs[0].stem}"))


def test_a_first_run_hashes_each_source_once_and_each_map_once(exact_world, tmp_path, monkeypatch):
    # maps are large (nuPlan's four: a 972 MB archive); logs are checked against a map already in the
    # folder, and in a fresh folder there is none to hash
    hashed = []
    digest = hashlib.file_digest
    monkeypatch.setattr(hashlib, "file_digest", lambda f, name: hashed.append(Path(f.name)) or digest(f, name))
    summary = ingest([exact_world.root], exact_world.maps, tmp_path / "scenes")
    maps = {map_gpkg_path(exact_world.maps, o.location) for o in summary.outcomes}
    assert sorted(hashed) == sorted([*exact_world.logs, *maps])


@pytest.mark.parametrize("workers", [1, 2])
def test_progress_is_reported_step_by_step_for_every_log(exact_world, tmp_path, workers):
    events = []
    ingest([exact_world.root], exact_world.maps, tmp_path / "scenes", IngestConfig(workers=workers),
           on_progress=lambda *e: events.append(e))
    for p in exact_world.logs:
        mine = [e for e in events if e[0] == p.stem]
        assert [done for _, done, _, _ in mine] == list(range(1, STEPS + 1))
        assert mine[0][3] == "read log" and mine[-1][3] == "published"


def test_schema_page_documents_every_column():
    page = (Path(S.__file__).parent / "SCHEMA.md").read_text()
    for table in S.LOG_TABLES + S.MAP_TABLES:
        section = page.split(f"## `{table.name}`")[1].split("\n## ")[0]
        for c in table.columns:
            assert f"| `{c.name}` | {c.type} |" in section, (table.name, c.name)


def test_rerun_is_a_no_op_and_force_rewrites_identically(exact_world, tmp_path):
    out = tmp_path / "scenes"
    ingest([exact_world.root], exact_world.maps, out)
    before = _tree(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")}
    again = ingest([exact_world.root], exact_world.maps, out)
    assert [o.status for o in again.outcomes] == [SKIPPED] * len(exact_world.logs)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")} == mtimes
    forced = ingest([exact_world.root], exact_world.maps, out, IngestConfig(force=True))
    assert [o.status for o in forced.outcomes] == [OK] * len(exact_world.logs)
    assert _tree(out) == before


def test_a_bad_log_among_good_ones_is_reported_and_the_rest_go_on(exact_world, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for p in exact_world.logs:
        shutil.copy(p, logs / p.name)
    bad = logs / "2021.06.01.10.00.00_veh-99_00000_00040.db"
    shutil.copy(exact_world.logs[0], bad)
    con = sqlite3.connect(bad)
    con.execute("UPDATE log SET logfile = ?", (bad.stem,))
    con.execute("UPDATE ego_pose SET x = NULL WHERE rowid = 7")
    con.commit()
    con.close()
    (logs / "2021.06.01.11.00.00_veh-98_00000_00040.db").write_bytes(b"not a database" * 100)
    out = tmp_path / "scenes"
    result = CliRunner().invoke(app, ["ingest", str(logs), "--maps", str(exact_world.maps), "--out", str(out)])
    assert result.exit_code == 1
    assert bad.name in result.output and "ego_pose" in result.output
    assert "veh-98" in result.output
    summary = ingest([logs], exact_world.maps, out)
    by_log = {o.log: o for o in summary.outcomes}
    assert by_log[bad.stem].status == FAILED and by_log[bad.stem].table == "ego_pose"
    assert [by_log[p.stem].status for p in exact_world.logs] == [SKIPPED] * len(exact_world.logs)
    assert not list(out.rglob(f"log={bad.stem}")) and not (out / "_logs" / f"{bad.stem}.json").exists()


@pytest.mark.parametrize("also_bad_tags", [False, True], ids=["boxes", "boxes-and-tags"])
def test_bad_boxes_read_beside_the_rest_are_reported_in_a_fixed_order(exact_world, tmp_path, also_bad_tags):
    # lidar_box is read on a thread of its own; an error of the other tables still comes first
    (log,) = _copies(exact_world, tmp_path / "logs", 1)
    con = sqlite3.connect(log)
    (box,) = con.execute("SELECT hex(token) FROM lidar_box WHERE rowid = 11").fetchone()
    con.execute("UPDATE lidar_box SET yaw = NULL WHERE rowid = 11")
    if also_bad_tags:
        con.execute("UPDATE scenario_tag SET lidar_pc_token = x'0000000000000000' WHERE rowid = 1")
    con.commit()
    con.close()
    out = tmp_path / "scenes"
    (outcome,) = ingest([log], exact_world.maps, out).outcomes
    assert outcome.status == FAILED
    if also_bad_tags:
        assert (outcome.table, outcome.column) == ("scenario_tag", "lidar_pc_token")
    else:
        assert (outcome.table, outcome.column, outcome.row) == ("lidar_box", "yaw", box.lower())
    assert not list(out.rglob("*.parquet")) and not (out / "_staging").exists()


def test_fail_fast_stops_at_the_first_bad_log(exact_world, tmp_path):
    logs = _copies(exact_world, tmp_path / "logs", 3)
    first = logs[0].with_name("2021.01.01.00.00.00_veh-01_00000_00040.db")  # sorts first
    first.write_bytes(b"truncated" * 10)
    summary = ingest([tmp_path / "logs"], exact_world.maps, tmp_path / "scenes", IngestConfig(keep_going=False))
    assert [o.status for o in summary.outcomes] == [FAILED] and summary.failed
    assert summary.outcomes[0].reason.startswith("not an SQLite database")


def _copies(exact_world, folder: Path, n: int) -> list[Path]:
    """``n`` logs renamed from the exact world's (file name and log.logfile agree)."""
    folder.mkdir()
    out = []
    for i in range(n):
        src = exact_world.logs[i % len(exact_world.logs)]
        dst = folder / f"2021.07.0{i + 1}.10.00.00_veh-{10 + i}_00000_00040.db"
        shutil.copy(src, dst)
        con = sqlite3.connect(dst)
        con.execute("UPDATE log SET logfile = ?", (dst.stem,))
        con.commit()
        con.close()
        out.append(dst)
    return out


def test_a_killed_run_then_a_rerun_gives_the_files_of_an_uninterrupted_run(exact_world, tmp_path):
    logs = _copies(exact_world, tmp_path / "logs", 4)
    reference = tmp_path / "reference"
    ingest(logs, exact_world.maps, reference)
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "tofg_cli.data", "ingest", *map(str, logs), "--maps", str(exact_world.maps),
           "--out", str(killed)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    # kill it in the middle: once the first log is complete, while the next one is being written
    while proc.poll() is None and time.monotonic() < deadline:
        if any(not m.name.startswith("map.") for m in (killed / "_logs").glob("*.json")):
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = ingest(logs, exact_world.maps, killed)
    assert SKIPPED in [o.status for o in first.outcomes]  # what was complete is kept
    assert _tree(killed) == _tree(reference)


def test_ray_and_the_local_pool_write_the_same_bytes(exact_world, tmp_path):
    local = tmp_path / "local"
    ray_out = tmp_path / "ray"
    ingest([exact_world.root], exact_world.maps, local, IngestConfig(workers=2))
    summary = ingest([exact_world.root], exact_world.maps, ray_out, IngestConfig(workers=2, executor="ray"))
    assert [o.status for o in summary.outcomes] == [OK] * len(exact_world.logs)
    assert _tree(ray_out) == _tree(local)


def test_a_map_without_the_layers_no_stage_uses_is_ingested(exact_world, tmp_path):
    """Issue 16 case 8: the devkit reads a map without traffic_lights (or the other feature layers
    no stage uses); so does ingest."""
    maps = tmp_path / "maps"
    shutil.copytree(exact_world.maps, maps)
    with LogDB(exact_world.logs[0]) as db:
        gpkg = map_gpkg_path(maps, db.log().map_version)
    con = sqlite3.connect(gpkg)
    for layer in ("traffic_lights", "crosswalks", "walkways", "boundaries"):
        con.execute(f'DROP TABLE "{layer}"')
    con.close()
    summary = ingest([exact_world.logs[0]], maps, tmp_path / "scenes")
    assert not summary.failed and summary.count(OK) == 1


def test_a_scenes_folder_from_before_drivable_area_gets_it_on_the_next_run(exact_world, tmp_path):
    out = tmp_path / "scenes"
    ingest([exact_world.root], exact_world.maps, out)
    # what ingest wrote before the table existed: no file, a marker without map_tables_version
    for marker_path in (out / layout.MARKERS).glob("map.*.json"):
        marker = json.loads(marker_path.read_text())
        del marker["map_tables_version"]
        del marker["rows"]["drivable_area"]
        marker_path.write_text(json.dumps(marker))
        (out / layout.MAPS / f"location={marker['map']}" / "drivable_area.parquet").unlink()
    again = ingest([exact_world.root], exact_world.maps, out)
    assert [o.status for o in again.outcomes] == [SKIPPED] * len(exact_world.logs)  # logs are not redone
    for marker_path in (out / layout.MARKERS).glob("map.*.json"):
        marker = json.loads(marker_path.read_text())
        assert marker["map_tables_version"] == S.MAP_TABLES_VERSION
        table = pq.read_table(out / layout.MAPS / f"location={marker['map']}" / "drivable_area.parquet")
        assert table.num_rows == marker["rows"]["drivable_area"] > 0
