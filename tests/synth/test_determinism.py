"""Same seed and arguments, same bytes: whatever the worker count."""

from __future__ import annotations

import hashlib
from pathlib import Path

from tofg_data.output_folders import MARKER
from tofg_data.synth.generate import SynthConfig, generate


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_identical_files_for_the_same_seed_any_worker_count(tmp_path):
    config = SynthConfig(logs=2, duration_s=30, seed=11, noise=True)
    generate(tmp_path / "a", config, workers=1)
    generate(tmp_path / "b", config, workers=2)
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert len(a) == 4 + 1 + 2 * 3 + 1 + 1  # 4 maps + index, 2 logs with 2 sidecars each, synth.json, the marker
    assert a == b


def test_another_seed_gives_another_world(tmp_path):
    generate(tmp_path / "a", SynthConfig(logs=1, duration_s=30, seed=1))
    generate(tmp_path / "b", SynthConfig(logs=1, duration_s=30, seed=2))
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    index = "maps/nuplan-maps-v1.0.json"  # names the four map versions: the same for any seed
    assert a.pop(index) == b.pop(index) and a.pop(MARKER) == b.pop(MARKER)
    assert not set(a.values()) & set(b.values())


def test_progress_follows_each_log_to_its_end(tmp_path):
    events = []
    stats = generate(tmp_path, SynthConfig(logs=2, duration_s=30, seed=5), workers=2,
                     on_progress=lambda *e: events.append(e))
    for s in stats:
        mine = [e for e in events if e[0] == s.log_name]
        done = [d for _, d, _, _ in mine]
        assert done == sorted(done) and done[-1] == mine[-1][2] and mine[-1][3] == "written"
