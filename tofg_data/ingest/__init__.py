"""`tofg-data ingest`: nuPlan log DBs to hive-partitioned Parquet scenes (see SCHEMA.md)."""
