"""`tofg-data build`: scenarios to sharded TOFG samples with a manifest (plan, jobs, run)."""

# the largest --shard-size-mb (BuildConfig.shard_size_mb), 100 GB: far over that is a mistake. Here,
# not in run.py, so that the command line declares it without importing the build.
MAX_SHARD_SIZE_MB = 100_000.0
