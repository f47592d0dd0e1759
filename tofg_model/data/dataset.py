"""Batches of a TOFG shard set streamed for training and evaluation: an ``IterableDataset`` whose
DataLoader workers return whole ``TofgBatch``es.

Order (all of it a function of the manifest, ``seed``, epoch, rank and worker; the same on every
machine and for any timing):

1. Partition: ``ShardSet.partition`` gives DDP rank ``r`` and DataLoader worker ``w`` the shards of
   slot ``r * W + w`` (``W`` = workers per rank, at least 1).
2. Shard shuffle (training): the shard order and the sample order inside each shard are permuted by
   ``ShardSet``'s deterministic shuffle with a seed drawn from (seed, epoch), the same on every rank.
3. Sample buffer (training): the slot's stream of (shard, sample) references goes through a
   WebDataset-style shuffle buffer of ``buffer_size`` places, whose draws come from (seed, epoch,
   rank, worker). The buffer holds references, not decoded samples: only samples about to be
   batched are decoded, so a worker holds one decoded batch (the DataLoader prefetches two per
   worker) plus a reference per sample of its shards.
4. Batches: each worker cuts its stream into batches of ``batch_size`` (its last one may be
   shorter) and collates them (``tofg_model.data.batch.collate``). The DataLoader hands batches
   out round-robin over the workers that still have some (``round_robin``): batch ``j`` of worker
   ``w`` comes in round ``j``, after the round's batches of lower workers.

DDP ranks must run the same number of optimizer steps, or the gradient all-reduce hangs. With
``equalise=True`` (training) every rank stops after ``min`` over ranks of its batch count, computed
from the sample counts and the partition: the surplus batches (the last rounds of the
fuller ranks) are left out of that epoch; a new shard shuffle each epoch leaves out different ones.
Evaluation (``equalise=False``) reads every sample exactly once.

A rank's own counts are read from its shards (opened and verified first), never from the manifest
alone: what it allocates (its order of references) is sized by them, so a lying manifest cannot
size anything. Other ranks' counts are the manifest's, used only as numbers (each at most 2^24,
checked when it was read); a rank whose shards hold other counts fails on its own verification.

Mid-epoch resume: ``set_epoch(epoch, skip=k)`` leaves out the first ``k`` batches of the epoch's
order (each worker drops its share of them as references, without decoding), so the run continues
with exactly the batches it had not yet seen.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator, Sequence
from typing import TypeVar

import numpy as np
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from tofg_data.shards.format import ShardFormatError
from tofg_data.shards.manifest import ShardEntry
from tofg_data.shards.shard_set import ShardSet, shuffled_order
from tofg_data.tofg.factorised import materialiser
from tofg_model.data.batch import TofgBatch, collate

SampleRef = tuple[ShardEntry, int]  # a shard and a sample index in it
T = TypeVar("T")


def epoch_shard_seed(seed: int, epoch: int) -> int:
    """The ``ShardSet`` shuffle seed of an epoch: one 63-bit integer from (seed, epoch)."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def buffer_shuffle(items: Sequence[T], size: int, draws: np.ndarray) -> list[T]:
    """``items`` through a shuffle buffer of ``size`` places: the first ``size`` fill it; each later
    item takes the place of a random one, which comes out; the rest come out in random order.
    ``draws`` holds one uint64 per item: item ``t >= size`` takes place ``draws[t] % size``; the
    draining uses the first ones (place ``draws[k] % places left``). An item comes out at most
    ``size`` places before its input position, so a buffer that spans a few shards mixes them."""
    buffer: list[T] = []
    out: list[T] = []
    for item, draw in zip(items, draws.tolist()):
        if len(buffer) < size:
            buffer.append(item)
            continue
        place = draw % size
        out.append(buffer[place])
        buffer[place] = item
    for draw in draws[:len(buffer)].tolist():  # drain with the draws the filling left unused
        place = draw % len(buffer)
        buffer[place], buffer[-1] = buffer[-1], buffer[place]  # swap the drawn one to the end, pop it
        out.append(buffer.pop())
    return out


def round_robin(counts: Sequence[int]) -> list[tuple[int, int]]:
    """The loader's order of (worker, batch) for workers with ``counts[w]`` batches: the
    DataLoader cycles over its workers, skipping those that have run out."""
    return [(w, j) for j in range(max(counts, default=0)) for w, c in enumerate(counts) if c > j]


class ShardBatches(IterableDataset):
    """Collated batches of one split of ``shard_set`` for DDP rank ``rank`` of ``world_size``, read
    by ``num_workers`` DataLoader workers (0: the main process). Build its DataLoader with
    ``make_loader`` (the worker count must match). See the module docstring for the order."""

    def __init__(self, shard_set: ShardSet, split: str, *, batch_size: int, shuffle: bool, seed: int = 0,
                 buffer_size: int = 256, rank: int = 0, world_size: int = 1, num_workers: int = 0,
                 equalise: bool = False) -> None:
        if split not in shard_set.splits:
            raise ValueError(f"{shard_set.location} has no split {split!r} (it has {', '.join(shard_set.splits)})")
        for name, value, minimum in (("batch size", batch_size, 1), ("shuffle buffer size", buffer_size, 1),
                                     ("number of DataLoader workers", num_workers, 0)):
            if value < minimum:
                raise ValueError(f"the {name} is {value}; it must be >= {minimum}")
        self.shard_set = shard_set
        self.split = split
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.buffer_size = buffer_size
        self.rank = rank
        self.world_size = world_size
        self.num_workers = num_workers
        self.equalise = equalise
        self.epoch = 0
        self.skip = 0
        shard_set.partition(split, rank=rank, world_size=world_size)  # bad rank arguments fail here

    @property
    def slots(self) -> int:
        """Readers per rank: the DataLoader workers, or the main process alone."""
        return max(1, self.num_workers)

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        """Read epoch ``epoch``'s order, leaving out its first ``skip`` batches (mid-epoch resume)."""
        self.epoch = epoch
        self.skip = skip
        if not 0 <= skip <= self.steps():
            raise ValueError(f"cannot skip {skip} batches of an epoch of {self.steps()}")

    def _shard_seed(self) -> int | None:
        return epoch_shard_seed(self.seed, self.epoch) if self.shuffle else None

    def _partition(self, rank: int, worker: int) -> tuple[ShardEntry, ...]:
        return self.shard_set.partition(self.split, rank=rank, world_size=self.world_size, worker=worker,
                                        num_workers=self.slots, shuffle_seed=self._shard_seed())

    def worker_batches(self, rank: int | None = None) -> list[int]:
        """Batches each worker of ``rank`` (default: this one) makes this epoch: from the verified
        sample counts of this rank's shards, the manifest's of another rank's (see the module
        docstring)."""
        rank = self.rank if rank is None else rank
        count = self.shard_set.verified_samples if rank == self.rank else (lambda entry: entry.samples)
        return [-(-sum(map(count, self._partition(rank, w))) // self.batch_size) for w in range(self.slots)]

    def steps(self) -> int:
        """Batches of this rank's epoch before any skip: its own count, or with ``equalise`` the
        smallest over ranks. Refuses an epoch in which some rank would get no batch at all."""
        if not self.equalise:
            return sum(self.worker_batches())
        counts = [sum(self.worker_batches(r)) for r in range(self.world_size)]
        if min(counts) == 0:
            raise ValueError(f"split {self.split!r} has {len(self.shard_set.shards(self.split))} shards: too few "
                             f"for {self.world_size} ranks x {self.slots} readers to all get one (batches per rank "
                             f"this epoch: {counts}); build smaller shards or use fewer ranks or workers")
        return min(counts)

    def __len__(self) -> int:
        """Batches this rank yields in the current epoch (after the skip)."""
        return self.steps() - self.skip

    def references(self, worker: int) -> list[SampleRef]:
        """The (shard, sample index) order that ``worker`` of this rank batches this epoch."""
        shard_seed = self._shard_seed()
        counts = [(e, self.shard_set.verified_samples(e)) for e in self._partition(self.rank, worker)]
        refs = [(e, int(i)) for e, n in counts
                for i in (range(n) if shard_seed is None else shuffled_order(shard_seed, e.file, n))]
        if shard_seed is None:
            return refs
        bits = np.random.PCG64(np.random.SeedSequence([self.seed, self.epoch, self.rank, worker]))
        return buffer_shuffle(refs, self.buffer_size, bits.random_raw(len(refs)))

    def __iter__(self) -> Iterator[TofgBatch]:
        info = get_worker_info()
        loader_worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        if workers != self.slots:
            raise RuntimeError(f"dataset made for {self.slots} readers runs in a DataLoader with {workers}: "
                               "build the loader with make_loader")
        order = round_robin(self.worker_batches())
        # The DataLoader's cycle starts at its worker 0. After a skip, the epoch's order goes on at the
        # reader after the one of the last skipped batch, so loader worker 0 plays that reader.
        first = 0 if self.skip == 0 else order[self.skip - 1][0] + 1
        worker = (loader_worker + first) % self.slots
        mine = [j for w, j in order[self.skip:self.steps()] if w == worker]
        refs = self.references(worker)
        size = self.batch_size
        transform = materialiser(self.shard_set.manifest.config)
        try:
            for j in mine:
                yield collate([self.shard_set.reader(entry).read(index, transform)
                               for entry, index in refs[j * size:(j + 1) * size]])
        except ShardFormatError as exc:
            if info is None:
                raise
            # the DataLoader would rebuild the error from its traceback text; the main process
            # raises it as it is (_Loader)
            yield exc


class _Loader(DataLoader):
    """A DataLoader that raises, as itself, a ``ShardFormatError`` that a worker handed over."""

    def __iter__(self) -> Iterator[TofgBatch]:
        for batch in super().__iter__():
            if isinstance(batch, ShardFormatError):
                raise batch
            yield batch


def make_loader(dataset: ShardBatches, *, pin_memory: bool = False) -> DataLoader:
    """The DataLoader of ``dataset``: its worker count, whole batches from the workers (no
    re-batching), workers made anew each epoch so they see ``set_epoch``. A bad sample read in
    a worker is raised in the main process as the ``ShardFormatError`` naming it."""
    return _Loader(dataset, batch_size=None, num_workers=dataset.num_workers, pin_memory=pin_memory,
                   worker_init_fn=_ignore_interrupts if dataset.num_workers else None)


def _ignore_interrupts(worker_id: int) -> None:
    # Ctrl-C reaches the whole process group: the main process decides when to stop (after a step,
    # with a checkpoint); a worker dying of it first would make the DataLoader fail instead
    signal.signal(signal.SIGINT, signal.SIG_IGN)
