"""`tofg-data build`: scenarios to sharded TOFG samples with a manifest (plan, jobs, run)."""
