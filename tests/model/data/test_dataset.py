"""ShardBatches: partition over ranks and DataLoader workers, the two-level shuffle from (seed,
epoch), equal step counts across DDP ranks, mid-epoch resume giving exactly the remaining batches,
and samples decoded only when batched. Samples are real TOFG samples of a hand-built world whose
``target[0, 2]`` is overwritten with a sample id, so every batch says which samples it holds."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.tofg.builders import ours
from tests.tofg.worlds import straight_lane_world
from tofg_data.shards import Manifest, ShardEntry, ShardSet, ShardWriter, write_manifest
from tofg_data.tofg.config import preset
from tofg_data.tofg.factorised import factorise
from tofg_model.data import dataset as dataset_module
from tofg_model.data import ShardBatches, TofgBatch, make_loader
from tofg_model.data.dataset import buffer_shuffle, round_robin

FAST = preset("fast")
LAYOUT = {"train": [5, 3, 4, 6, 2, 7, 1, 4], "val": [3, 2]}  # 32 train samples in 8 shards of unequal size


def world_sample(speed: float) -> dict[str, np.ndarray]:
    """A fast-preset TOFG sample: the ego drives along a straight lane at ``speed`` m/s."""
    scene_map, log, anchor = straight_lane_world(length_m=60.0, ego=lambda t: (2.0 + speed * t, 0.0, 0.0),
                                                 ego_velocity=(speed, 0.0))
    return ours(scene_map, log, anchor, FAST)


def write_shard_set(root: Path, layout: Mapping[str, list[int]], make: Callable[[int], dict[str, np.ndarray]],
                    tofg: dict | None = None) -> Manifest:
    """A factorised shard set at ``root`` built as ``tofg-data build`` lays it out: ``layout`` maps
    split -> samples per shard; ``make(i)`` gives sample ``i``, ids counting on across splits."""
    shards, first = [], 0
    for split, counts in layout.items():
        for k, count in enumerate(counts):
            with ShardWriter(root / split / f"shard-{k:05d}.tofg") as writer:
                for i in range(first, first + count):
                    writer.add(factorise(make(i)))
            info = writer.close()
            shards.append(ShardEntry(f"{split}/{info.file}", split, info.samples, info.bytes, info.sha256))
            first += count
    config = {"tofg": FAST.to_dict() if tofg is None else tofg, "storage": "factorised"}
    manifest = Manifest.create(config=config, code_version="test", shards=shards, sources={})
    write_manifest(root, manifest)
    return manifest


@pytest.fixture(scope="module")
def shard_root(tmp_path_factory) -> Path:
    base = world_sample(3.0)

    def tagged(i: int) -> dict[str, np.ndarray]:
        sample = {k: v.copy() for k, v in base.items()}
        sample["target"][0, 2] = i
        return sample

    root = tmp_path_factory.mktemp("tagged")
    write_shard_set(root, LAYOUT, tagged)
    return root


@pytest.fixture
def shards(shard_root, tmp_path) -> ShardSet:
    with ShardSet.open(shard_root, cache_dir=tmp_path / "cache") as shard_set:
        yield shard_set


def ids(batch: TofgBatch) -> list[int]:
    return batch.target[:, 0, 2].to(torch.int64).tolist()


def epoch_batches(dataset: ShardBatches, epoch: int, skip: int = 0) -> list[list[int]]:
    dataset.set_epoch(epoch, skip)
    return [ids(b) for b in make_loader(dataset)]


def expected_batches(dataset: ShardBatches) -> list[list[int]]:
    """The documented order: each worker's references cut into batches, handed out round-robin."""
    refs = [dataset.references(w) for w in range(dataset.slots)]
    size = dataset.batch_size
    sample_id = {(e.file, i): n for n, (e, i) in enumerate((e, i) for e in dataset.shard_set.shards("train")
                                                            for i in range(e.samples))}
    return [[sample_id[(e.file, i)] for e, i in refs[w][j * size:(j + 1) * size]]
            for w, j in round_robin(dataset.worker_batches())][:dataset.steps()]


def test_buffer_shuffle_exact_order():
    # fill [a, b]; c replaces place 1 (b out); d replaces place 0 (a out); drain: place 2 % 2 of [d, c] -> d, c
    assert buffer_shuffle(list("abcd"), 2, np.array([2, 5, 1, 4], dtype=np.uint64)) == list("badc")
    assert buffer_shuffle(list("abcd"), 1, np.zeros(4, dtype=np.uint64)) == list("abcd")
    items = list(range(50))
    shuffled = buffer_shuffle(items, 8, np.random.PCG64(1).random_raw(50))
    assert sorted(shuffled) == items and shuffled != items
    assert all(pos >= item - 8 for pos, item in enumerate(shuffled))  # at most `size` places early


def test_round_robin_skips_workers_that_ran_out():
    assert round_robin([2, 0, 3, 1]) == [(0, 0), (2, 0), (3, 0), (0, 1), (2, 1), (2, 2)]


def test_unshuffled_split_is_read_once_in_manifest_order(shards):
    dataset = ShardBatches(shards, "val", batch_size=2, shuffle=False)
    assert epoch_batches(dataset, 0) == [[32, 33], [34, 35], [36]]
    assert len(dataset) == 3


def test_before_the_buffer_the_order_is_the_shard_sets_shuffle(shards):
    dataset = ShardBatches(shards, "train", batch_size=3, shuffle=True, seed=5, buffer_size=1, rank=1,
                           world_size=2, num_workers=2)
    dataset.set_epoch(4)
    seed = dataset_module.epoch_shard_seed(5, 4)
    for worker in range(2):
        via_set = [int(s["target"][0, 2]) for s in shards.samples("train", rank=1, world_size=2, worker=worker,
                                                                   num_workers=2, shuffle_seed=seed)]
        refs = dataset.references(worker)
        assert [int(shards.reader(e)[i]["target"][0, 2]) for e, i in refs] == via_set


def test_ranks_and_workers_partition_the_split(shards):
    seen = []
    for rank in range(2):
        dataset = ShardBatches(shards, "train", batch_size=3, shuffle=True, seed=0, rank=rank, world_size=2,
                               num_workers=2)
        batches = epoch_batches(dataset, 1)
        assert batches == expected_batches(dataset)
        seen += [i for b in batches for i in b]
    assert sorted(seen) == list(range(32))


def test_shuffle_is_deterministic_per_seed_and_epoch(shards):
    def run(seed: int, epoch: int, workers: int) -> list[list[int]]:
        return epoch_batches(ShardBatches(shards, "train", batch_size=3, shuffle=True, seed=seed,
                                          num_workers=workers), epoch)

    first = run(0, 0, 2)
    assert first == run(0, 0, 2) == expected_batches(ShardBatches(shards, "train", batch_size=3, shuffle=True,
                                                                   num_workers=2))
    assert sorted(i for b in first for i in b) == list(range(32))
    assert first != run(0, 1, 2) and first != run(1, 0, 2)
    single = run(0, 0, 0)
    assert single != first and sorted(i for b in single for i in b) == list(range(32))  # the partition changed


def test_ddp_ranks_run_equal_step_counts(shards):
    ranks = [ShardBatches(shards, "train", batch_size=2, shuffle=True, seed=3, rank=r, world_size=3, num_workers=2,
                          equalise=True) for r in range(3)]
    for epoch in range(3):
        runs = [epoch_batches(d, epoch) for d in ranks]
        own = [sum(d.worker_batches()) for d in ranks]
        assert len(set(own)) > 1  # the ranks' shards hold different numbers of batches
        assert [len(r) for r in runs] == [min(own)] * 3 == [len(d) for d in ranks]
        for d, batches in zip(ranks, runs):
            assert batches == expected_batches(d)[:min(own)]


def test_a_rank_opens_only_its_own_shards_to_count_them(shards):
    """Its counts are verified from its shards; the other ranks' come from the manifest, as numbers."""
    dataset = ShardBatches(shards, "train", batch_size=2, shuffle=True, rank=1, world_size=3, num_workers=2,
                           equalise=True)
    dataset.set_epoch(0)
    own = {e.file for w in range(2) for e in dataset._partition(1, w)}
    assert set(shards._readers) == own and len(own) < len(shards.shards("train"))


def test_too_few_shards_for_the_ranks_is_refused(shards):
    dataset = ShardBatches(shards, "val", batch_size=2, shuffle=True, rank=0, world_size=2, num_workers=2,
                           equalise=True)
    with pytest.raises(ValueError, match="split 'val' has 2 shards: too few for 2 ranks x 2 readers"):
        dataset.steps()
    with pytest.raises(ValueError, match="has no split 'dev'"):
        ShardBatches(shards, "dev", batch_size=2, shuffle=False)


@pytest.mark.parametrize("workers", [0, 2])
def test_mid_epoch_resume_yields_exactly_the_remaining_batches(shards, workers):
    dataset = ShardBatches(shards, "train", batch_size=3, shuffle=True, seed=7, rank=0, world_size=2,
                           num_workers=workers, equalise=True)
    whole = epoch_batches(dataset, 2)
    for skip in (1, 2, 3, len(whole) - 1, len(whole)):
        assert epoch_batches(dataset, 2, skip) == whole[skip:], skip
        assert len(dataset) == len(whole) - skip
    with pytest.raises(ValueError, match="cannot skip"):
        dataset.set_epoch(2, len(whole) + 1)


def test_skipped_batches_are_not_decoded(shards, monkeypatch):
    decoded = []
    real = dataset_module.materialiser
    monkeypatch.setattr(dataset_module, "materialiser", lambda config: lambda s: decoded.append(1) or real(config)(s))
    dataset = ShardBatches(shards, "train", batch_size=4, shuffle=True)
    remaining = epoch_batches(dataset, 0, skip=5)
    assert len(decoded) == sum(len(b) for b in remaining) == 32 - 5 * 4


def test_batches_hold_the_materialised_graphs(shards):
    dataset = ShardBatches(shards, "val", batch_size=2, shuffle=False)
    batch = next(iter(make_loader(dataset)))
    one = world_sample(3.0)
    n, e = len(one["node_features"]), one["edge_index"].shape[1]
    assert batch.x.shape == (2 * n, 16) and batch.edge_index.shape == (2, 2 * e)
    assert torch.equal(batch.x[:n], torch.from_numpy(one["node_features"]))
    assert torch.equal(batch.edge_index[:, e:], torch.from_numpy(one["edge_index"]).long() + n)
    assert batch.batch.tolist() == [0] * n + [1] * n
