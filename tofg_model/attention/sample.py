"""What one ``tofg-model attention`` call looks at: a checkpoint's model (loaded only through
``tofg_model.checkpoint``) run on one sample of a shard set, named by its index in a split or by
its anchor token, and the ego's attention of that run (``tofg_model.attention.weights``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import decode_provenance
from tofg_model.attention.weights import Attention, check_supported, ego_attention
from tofg_model.checkpoint import check_shards, model_from_checkpoint, read_checkpoint
from tofg_model.data import collate


@dataclass(frozen=True)
class SampleAttention:
    """The ego's attention of ``model`` (a registry name) on sample ``index`` of ``split``."""

    model: str
    split: str
    index: int
    provenance: dict
    sample: dict[str, np.ndarray]  # materialised tensors
    stages: dict[str, Attention]  # tofg_model.attention.weights.ego_attention's, for this sample


def find_sample(shard_set: ShardSet, split: str, ident: str) -> tuple[int, dict[str, np.ndarray]]:
    """The index and the materialised tensors of the sample ``ident`` names in ``split``: its index
    in the split (counting through the shards in manifest order), or its anchor token (as
    ``tofg-data render --scenario`` reads a scenario: digits below the split's size are an index)."""
    if split not in shard_set.splits:
        raise ValueError(f"{shard_set.location} has no split {split!r} (it has {', '.join(shard_set.splits)})")
    size = shard_set.__len__(split)
    materialise = materialiser(shard_set.manifest.config)
    if ident.isdigit() and int(ident) < size:
        return int(ident), shard_set.get(split, int(ident), materialise)
    # only the provenance is kept of the samples passed over
    tokens = shard_set.samples(split, transform=lambda s: decode_provenance(s["provenance"]).get("anchor_token"))
    for index, token in enumerate(tokens):
        if token == ident:
            return index, shard_set.get(split, index, materialise)
    raise ValueError(f"no sample {ident!r} in split {split!r}: give an index below {size} or an anchor token")


def sample_attention(checkpoint_path: Path, shards: str | Path, split: str, ident: str, *,
                     cache_dir: Path | None = None,
                     cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> SampleAttention:
    """Load the checkpoint, refuse shards of another TOFG config and models without attention
    (``NoAttention``) before any sample is read, and run the model on the sample ``ident`` names."""
    checkpoint = read_checkpoint(checkpoint_path)
    name = checkpoint.model_name
    check_supported(name)
    with ShardSet.open(shards, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes) as shard_set:
        check_shards(checkpoint, shard_set.location, shard_set.manifest)
        index, sample = find_sample(shard_set, split, ident)
    model = model_from_checkpoint(checkpoint).eval()
    stages = ego_attention(name, model, collate([sample]))[0]
    return SampleAttention(name, split, index, decode_provenance(sample["provenance"]), sample, stages)
