"""Diagnostics of a model's inside (``tofg-model diagnose``): embedding norms, attention entropy,
dead ReLU units, gradient norms per part and linear probes of what each stage carries."""
