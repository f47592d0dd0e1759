"""Pictures of nuPlan-format data (PNG, matplotlib's Agg backend: no display needed)."""
