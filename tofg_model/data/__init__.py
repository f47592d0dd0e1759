"""Shards to batches: ``ShardBatches`` streams a split as collated ``TofgBatch``es."""

from tofg_model.data.batch import TofgBatch, collate
from tofg_model.data.dataset import ShardBatches, make_loader

__all__ = ["ShardBatches", "TofgBatch", "collate", "make_loader"]
