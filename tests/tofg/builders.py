"""The two TOFG builders with one signature: ours (static map built on the spot) and the reference."""

from __future__ import annotations

from tests.tofg.reference_tofg import reference_build
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.static_map import build_static_map


def ours(scene_map, log, anchor, config):
    return build_tofg(build_static_map(scene_map, config), log, anchor, config)


BUILDERS = {"ours": ours, "reference": reference_build}
