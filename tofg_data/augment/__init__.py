"""`tofg-data perturb`: scenario tables joined into one training table with perturbed copies of
its training rows (``perturbed_copies.py``), for planners that must recover from their own drift
in closed loop."""

from tofg_data.augment.perturbed_copies import PerturbConfig, PerturbReport, perturb_tables, with_perturbed_copies

__all__ = ["PerturbConfig", "PerturbReport", "perturb_tables", "with_perturbed_copies"]
