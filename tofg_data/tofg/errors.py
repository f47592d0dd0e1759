"""The one error of a sample that cannot be built (its reason goes to the build's failure list)."""


class SampleError(ValueError):
    """A scenario that cannot become a sample: history or future outside the log, a gap in frames."""


class SampleFormatError(ValueError):
    """A stored sample whose tensors break the layout of ``sample.TENSORS`` (or of its factorised
    form): a missing tensor, a wrong dtype or shape, an index out of range, a non-finite value, or
    more bytes once materialised than the limit. Raised before anything is sized from the bad value;
    shard readers re-raise it as a ``ShardFormatError`` naming the shard and the sample."""
