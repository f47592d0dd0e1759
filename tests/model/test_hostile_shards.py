"""A shard set from a stranger is untrusted input (issue 16). A lying manifest, a sample whose
stored shapes describe gigabytes, a mutated size, shape, count or offset: every command either
works or fails with one named error, and its peak memory stays under a fixed bound measured here
with tracemalloc (numpy registers every array it allocates with it)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app
from tests.model.data.test_dataset import FAST, world_sample
from tests.shards import reseal
from tests.tofg.builders import ours
from tests.tofg.worlds import straight_lane_world
from tofg_data.dataset.inspection import inspect_shards
from tofg_data.shards import (Manifest, ShardEntry, ShardFormatError, ShardSet, ShardWriter, verify_shards,
                              write_manifest)
from tofg_data.shards.format import HEADER_SIZE, INDEX_DTYPE
from tofg_data.tofg.factorised import MAX_SAMPLE_MB_ENV, factorise, materialise, materialiser
from tofg_model.data import ShardBatches, make_loader

HONEST = factorise(world_sample(3.0))
HONEST_BYTES = sum(v.nbytes for v in materialise(HONEST).values())  # the largest honest sample (all are alike)
# what any read may take beside the samples: a shard's 1 MiB read buffer, the interpreter's and
# rich's own objects (measured: under 1 MiB once the modules are imported, see warm_imports)
FIXED_BYTES = 4 << 20


def write_set(root: Path, stored: list[dict[str, np.ndarray]]) -> Manifest:
    """A set of one train shard holding ``stored`` (as given, factorised or not) and a val shard
    of one honest sample, laid out as ``tofg-data build`` does."""
    entries = []
    for split, samples in (("train", stored), ("val", [HONEST])):
        with ShardWriter(root / split / "shard-00000.tofg") as writer:
            for s in samples:
                writer.add(s)
        info = writer.close()
        entries.append(ShardEntry(f"{split}/{info.file}", split, info.samples, info.bytes, info.sha256))
    manifest = Manifest.create(config={"tofg": FAST.to_dict(), "storage": "factorised"}, code_version="test",
                               shards=entries, sources={})
    write_manifest(root, manifest)
    return manifest


def peak_bytes(run: Callable[[], object]) -> tuple[int, object]:
    """(peak bytes traced while ``run`` ran, its result or the exception it raised)."""
    tracemalloc.start()
    try:
        outcome = run()
    except Exception as exc:  # the caller checks which
        outcome = exc
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak, outcome


def train_batches(root: Path) -> int:
    """What ``train`` reads: the dataset sized from the set, every batch decoded and collated."""
    with ShardSet.open(root) as shard_set:
        data = ShardBatches(shard_set, "train", batch_size=2, shuffle=True)
        data.set_epoch(0)
        return sum(1 for _ in make_loader(data))


@pytest.fixture(scope="module", autouse=True)
def warm_imports(tmp_path_factory):
    """Run every measured command once on an honest set, so that the modules they import on
    first use are not counted as what a mutation made them allocate."""
    root = tmp_path_factory.mktemp("warm")
    write_set(root, [HONEST])
    train_batches(root)
    inspect_shards(root)
    for command in ("verify", "inspect"):
        assert CliRunner().invoke(data_app, [command, str(root)]).exit_code == 0


def with_tensor(name: str, value: np.ndarray) -> dict[str, np.ndarray]:
    return {**HONEST, name: value}


@pytest.mark.parametrize("samples, reason", [
    (1 << 40, "shards[0].samples is 1099511627776; a shard holds at most 16777216"),  # the case
    (1 << 24, "train/shard-00000.tofg: file is 2248 bytes, the manifest says 1125899906842624"),  # within limits
])
def test_a_lying_manifest_sizes_nothing(tmp_path, samples, reason):
    """Case 1: a shard's sample count and size overclaimed (2^50 bytes): train refuses it in a
    line, naming the manifest or the shard, before sizing anything from the claim."""
    write_set(tmp_path, [HONEST, HONEST])
    text = json.loads((tmp_path / "manifest.json").read_text())
    text["shards"][0].update(samples=samples, bytes=1 << 50)
    (tmp_path / "manifest.json").write_text(json.dumps(text))
    assert not verify_shards(tmp_path).ok
    peak, outcome = peak_bytes(lambda: train_batches(tmp_path))
    assert isinstance(outcome, ShardFormatError) and reason in str(outcome) and peak < FIXED_BYTES
    result = CliRunner().invoke(model_app, ["train", "--shards", str(tmp_path), "--out", str(tmp_path / "run"),
                                            "--budget", "smoke", "--workers", "0", "--device", "cpu"])
    assert isinstance(result.exception, SystemExit) and result.exit_code != 0  # not an uncaught error
    assert "error:" in result.output and "Traceback" not in result.output
    assert reason.split(":")[0] in " ".join(result.output.split())


@pytest.mark.parametrize("name, value, reason", [
    # case 2: 16 MB of zeros (a 1 KB frame) that would materialise to 1 GB
    ("lights", np.zeros((4000, 4000), np.uint8), "dimension T"),
    # (2^28, 0): no data at all, but 64 static edges repeated over 2^28 frames
    ("lights", np.zeros((1 << 28, 0), np.uint8), "dimension T"),
    ("static_edge_index", np.full((2, 316), 10**6, np.int32), "outside"),
    ("occupied_index", np.arange(51, dtype=np.int32)[::-1].copy(), "ascending"),
    ("dynamic_edge_type", np.zeros(83, np.uint8), "outside"),
    ("target", np.full((12, 3), np.nan, np.float32), "NaN"),
    ("provenance", np.frombuffer(b"[1, 2]", np.uint8), "provenance"),
    ("agent_history", np.zeros((2, 4, 7), np.float32), "dimension T"),
])
def test_stored_shapes_and_values_are_checked_before_materialising(tmp_path, name, value, reason):
    """Every shape is checked against the others and the limit, every index against its range,
    before an output is allocated; verify refuses what train and inspect would."""
    root = tmp_path / "set"
    write_set(root, [HONEST, with_tensor(name, value)])
    report = verify_shards(root, sample_check=materialiser)
    assert [(p.shard, p.sample) for p in report.problems] == [("train/shard-00000.tofg", 1)]
    assert reason in report.problems[0].reason
    for run in (lambda: train_batches(root), lambda: inspect_shards(root)):
        peak, outcome = peak_bytes(run)
        assert isinstance(outcome, ShardFormatError) and outcome.sample == 1, outcome
        assert peak < 2 * max(value.nbytes, HONEST_BYTES) + FIXED_BYTES


def test_every_sample_has_the_frames_and_steps_of_the_sets_config(tmp_path):
    """A sample consistent in itself but of another history length would break batching: refused
    against the manifest's TOFG config, by verify as by train."""
    scene_map, log, anchor = straight_lane_world(length_m=60.0, ego=lambda t: (2.0 + 3.0 * t, 0.0, 0.0),
                                                 ego_velocity=(3.0, 0.0))
    other = factorise(ours(scene_map, log, anchor, dataclasses.replace(FAST, history_frames=4)))
    root = tmp_path / "set"
    write_set(root, [HONEST, other])
    report = verify_shards(root, sample_check=materialiser)
    assert [str(p) for p in report.problems] == [
        f"train/shard-00000.tofg: sample 1: 4 history frames; the shard set's TOFG config has {FAST.history_frames}"]
    peak, outcome = peak_bytes(lambda: train_batches(root))
    assert isinstance(outcome, ShardFormatError) and outcome.sample == 1


def test_a_consistent_sample_over_the_limit_is_refused_by_size(tmp_path, monkeypatch):
    """All shapes agree, but materialised the sample would take more than $TOFG_MAX_SAMPLE_MB."""
    t, n = 5, 800  # 800 nodes a frame: 256 KB materialised, over a limit of 0.1 MiB
    big = {**HONEST, "static_nodes": np.zeros((n, 5), np.float32), "lights": np.zeros((t, n), np.uint8)}
    monkeypatch.setenv(MAX_SAMPLE_MB_ENV, "0.1")
    with pytest.raises(ValueError, match=r"materialised, the sample would take \d+ bytes; the limit is 104857"):
        materialise(big)
    monkeypatch.setenv(MAX_SAMPLE_MB_ENV, "1")
    assert materialise(big)["node_features"].shape == (t * n, 16)
    monkeypatch.setenv(MAX_SAMPLE_MB_ENV, "-3")
    with pytest.raises(ValueError, match=r"\$TOFG_MAX_SAMPLE_MB is '-3'"):
        materialise(big)


def test_cli_names_the_bad_sample_in_one_line(tmp_path):
    root = tmp_path / "set"
    write_set(root, [HONEST, with_tensor("lights", np.zeros((4000, 4000), np.uint8))])
    assert (root / "train" / "shard-00000.tofg").stat().st_size < 50_000
    for app, args in ((data_app, ["verify", str(root)]), (data_app, ["inspect", str(root)]),
                      (model_app, ["train", "--shards", str(root), "--out", str(tmp_path / "run"), "--budget",
                                   "smoke", "--workers", "1", "--device", "cpu"])):
        result = CliRunner().invoke(app, args)
        # verify reports the set's problems (1); the others refuse the set as input (2): tofg_cli/common.py, ERRORS
        assert result.exit_code == (1 if args[0] == "verify" else 2), result.output
        assert "train/shard-00000.tofg: sample 1: tensor 'lights' has shape (4000, 4000)" in result.output
        assert "Traceback" not in result.output


# --- the class: random mutations of a valid shard and manifest ---------------------------------

SIZE_FIELDS = ("samples", "bytes")
# The bound on what reading a mutation may take: twice its largest stored sample (what the bytes
# honestly describe: the decoded record, and a copy), three times the limit on one materialised
# sample ($TOFG_MAX_SAMPLE_MB, set to twice the honest sample: its output, the collated batch and a
# copy), and FIXED_BYTES.
LIMIT_BYTES = 2 * HONEST_BYTES


def bound_bytes(stored_bytes: int) -> int:
    return 2 * stored_bytes + 3 * LIMIT_BYTES + FIXED_BYTES


@st.composite
def mutations(draw) -> tuple[str, object]:
    """One mutation: of a stored tensor's shape (data to match, so only the checks can stop it),
    of the manifest's counts, or of the index's offsets or sizes (resealed past the crc32s)."""
    kind = draw(st.sampled_from(["shape", "manifest", "index"]))
    huge = st.sampled_from([0, 1, 2, 7, 255, 4000, 1 << 16, 1 << 20, 1 << 28, 1 << 31, 1 << 40])
    if kind == "shape":
        name = draw(st.sampled_from(sorted(HONEST)))
        dims = draw(st.lists(huge, min_size=0, max_size=3))
        return kind, (name, tuple(dims))
    if kind == "manifest":
        return kind, (draw(st.sampled_from(SIZE_FIELDS)), draw(huge))
    return kind, (draw(st.sampled_from(["offset", "size"])), draw(st.integers(0, 2)), draw(huge))


def mutate(root: Path, kind: str, what: object) -> int | None:
    """Write the mutated set at ``root``; return its largest stored sample's bytes, or None if the
    mutation cannot be written (a shape whose data alone would be over 16 MB: the test does not
    make what a stranger would have to send)."""
    stored = [HONEST, HONEST, HONEST]
    if kind == "shape":
        name, dims = what
        if np.prod(dims, dtype=object) * HONEST[name].itemsize > 16 << 20:
            return None
        try:
            stored[1] = with_tensor(name, np.zeros(dims, HONEST[name].dtype))
        except ValueError:  # numpy refuses dimensions whose product, zeros left out, overflows
            return None
    write_set(root, stored)
    manifest_path, shard = root / "manifest.json", root / "train" / "shard-00000.tofg"
    if kind == "manifest":
        field, value = what
        text = json.loads(manifest_path.read_text())
        text["shards"][0][field] = value
        manifest_path.write_text(json.dumps(text))
    elif kind == "index":
        field, i, value = what
        data = bytearray(shard.read_bytes())
        index = np.frombuffer(data, INDEX_DTYPE, 3, HEADER_SIZE).copy()
        index[field][i] = min(value, np.iinfo(index[field].dtype).max)
        data[HEADER_SIZE:HEADER_SIZE + index.nbytes] = index.tobytes()
        shard.write_bytes(reseal(bytes(data)))
        text = json.loads(manifest_path.read_text())  # the manifest vouches for the mutated bytes
        text["shards"][0]["sha256"] = hashlib.sha256(shard.read_bytes()).hexdigest()
        manifest_path.write_text(json.dumps(text))
    return max(sum(v.nbytes for v in sample.values()) for sample in stored)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutation=mutations())
def test_every_mutation_works_or_fails_with_one_named_error_in_bounded_memory(tmp_path_factory, monkeypatch,
                                                                               mutation):
    monkeypatch.setenv(MAX_SAMPLE_MB_ENV, str(LIMIT_BYTES / (1 << 20)))
    root = tmp_path_factory.mktemp("mutated")
    stored_bytes = mutate(root, *mutation)
    if stored_bytes is None:
        return
    bound = bound_bytes(stored_bytes)
    verified = verify_shards(root, sample_check=materialiser)
    for command, run in (("train", lambda: train_batches(root)), ("inspect", lambda: inspect_shards(root))):
        peak, outcome = peak_bytes(run)
        assert peak < bound, (mutation, command, peak)
        if isinstance(outcome, Exception):
            assert isinstance(outcome, ShardFormatError), (mutation, command, repr(outcome))
            assert not verified.ok, (mutation, command)  # what verify passes can be trained on
        elif command == "train":  # what train reads whole, verify checks whole (inspect reads a part)
            assert verified.ok, mutation
    for args in (["verify", str(root)], ["inspect", str(root)]):  # the commands themselves: no traceback
        peak, result = peak_bytes(lambda: CliRunner().invoke(data_app, args))
        # verify reports problems (1); inspect refuses a set it cannot read (2): tofg_cli/common.py, ERRORS
        assert peak < bound and result.exit_code in ((0, 1) if args[0] == "verify" else (0, 2)), (mutation, args,
                                                                                                   result.output)
        assert result.exception is None or isinstance(result.exception, SystemExit), (mutation, args, result.output)
        assert args[0] != "verify" or (result.exit_code == 0) == verified.ok
