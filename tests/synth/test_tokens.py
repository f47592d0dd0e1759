from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.synth.tokens import hex_tokens, make_tokens, name_key, token_array


@settings(max_examples=30, deadline=None)
@given(key=st.integers(0, 2**64 - 1), n=st.integers(0, 5000))
def test_tokens_unique_uuid5_shaped_and_deterministic(key, n):
    raw = make_tokens(key, n)
    assert raw.shape == (n, 8) and raw.dtype == np.uint8
    hexes = hex_tokens(raw)
    assert len(set(hexes.tolist())) == n
    assert all(len(h) == 16 and h[12] == "5" for h in hexes)
    assert np.array_equal(raw, make_tokens(key, n))


def test_hex_matches_bytes_and_nulls_survive_arrow():
    raw = make_tokens(name_key("log", "lidar_pc"), 4)
    assert hex_tokens(raw).tolist() == [bytes(r).hex() for r in raw]
    col = token_array(raw, np.array([True, False, True, True]))
    assert col.to_pylist() == [bytes(raw[0]), None, bytes(raw[2]), bytes(raw[3])]


def test_keys_separate_tables_and_logs():
    a = make_tokens(name_key("log-a", "lidar_box"), 1000)
    b = make_tokens(name_key("log-b", "lidar_box"), 1000)
    c = make_tokens(name_key("log-a", "track"), 1000)
    sets = [set(hex_tokens(x).tolist()) for x in (a, b, c)]
    assert not (sets[0] & sets[1]) and not (sets[0] & sets[2])
    assert name_key("log-a", "track") == name_key("log-a", "track")
