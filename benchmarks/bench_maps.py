"""Reading a city-sized map: ``read_map`` beside the bare minimum a reader must do.

The map is a procedural city of real size (a 14 x 14 grid, thousands of lanes and connectors)
written by our writer. Side by side: ``read_map`` (validation, GPB decode, projection, the typed
model) against a bare SELECT + header strip + ``shapely.from_wkb`` + pyproj of the same layers.

    .venv/bin/python benchmarks/bench_maps.py [--grid 14]
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np
import shapely

from tofg_data.nuplan.locations import location
from tofg_data.nuplan.map_layers import LAYERS
from tofg_data.nuplan.map_reader import read_map
from tofg_data.nuplan.map_writer import write_maps_root
from tofg_data.nuplan.projection import transformer
from tofg_data.synth.city import CityConfig, build_city
from tofg_data.synth.map_export import city_layers


def bare_read(gpkg: Path, epsg: int) -> None:
    con = sqlite3.connect(f"file:{gpkg}?mode=ro", uri=True)
    tr = transformer(4326, epsg)
    for layer in LAYERS:
        if layer.geometry_type is None:
            continue
        blobs = [r[0] for r in con.execute(f"SELECT geom FROM {layer.name}")]
        env = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}
        geoms = shapely.from_wkb([b[8 + env[(b[3] >> 1) & 7]:] for b in blobs])
        shapely.transform(geoms, lambda c: np.column_stack(tr.transform(c[:, 0], c[:, 1])))
    con.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=14)
    args = parser.parse_args()
    loc = location("us-nv-las-vegas-strip")
    config = CityConfig(nodes_x=args.grid, nodes_y=args.grid)
    layers = city_layers(build_city(loc, config, np.random.default_rng(0)))
    features = sum(len(v.fid) for v in layers.values())
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t = time.perf_counter()
        write_maps_root(root, {loc.map_name: layers})
        t_write = time.perf_counter() - t
        gpkg = root / loc.map_name / loc.map_version / "map.gpkg"
        t = time.perf_counter()
        m = read_map(root, loc.map_name)
        t_read = time.perf_counter() - t
        t = time.perf_counter()
        bare_read(gpkg, loc.epsg)
        t_bare = time.perf_counter() - t
        size = gpkg.stat().st_size
    print(f"map: {features:,} features ({len(m.lanes):,} lanes + connectors), {size / 1e6:.1f} MB gpkg")
    print(f"{'operation':<44} {'s':>7} {'ratio to bare':>14}")
    print(f"{'write_maps_root':<44} {t_write:7.2f} {'':>14}")
    print(f"{'read_map (checked, typed model)':<44} {t_read:7.2f} {t_read / t_bare:13.2f}x")
    print(f"{'bare select + from_wkb + pyproj':<44} {t_bare:7.2f} {1.0:13.2f}x")


if __name__ == "__main__":
    main()
