"""The one error of a sample that cannot be built (its reason goes to the build's failure list)."""


class SampleError(ValueError):
    """A scenario that cannot become a sample: history or future outside the log, a gap in frames."""
