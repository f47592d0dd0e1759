"""Experiments over many runs: ``compare`` (Tables III and I), ``reproduce`` (the paper end to end),
``breakdown`` (errors per kind of sample) and a run folder's ``REPORT.md``."""
