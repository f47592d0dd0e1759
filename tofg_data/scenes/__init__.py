"""Readers of the scenes folder that ingest writes (maps and per-log tables), for the stages after it."""
