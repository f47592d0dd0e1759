"""Training (``tofg-model train``): the loop, the named budgets, the learning-rate schedule and the
objective each model trains on."""
