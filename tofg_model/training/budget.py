"""Named training budgets: ``tofg-model train / compare --budget paper|cpu|smoke`` fills in the
training settings below; any explicit flag overrides its field.

- ``paper``: the paper's protocol (section IV): Adam, lr 1e-5, batch 3, 60 epochs, constant rate.
  The paper trains Table I's two LaneGCN orders for 30 epochs; ``compare`` reads Table I from
  the same runs as Table III, so both orders get the 60 epochs here.
- ``cpu``: what a 2-core CPU machine finishes: ``compare --models all`` on ~1,600 training samples
  at the ``fast`` preset in about 30 minutes a seed (three seeds in ``make reproduce BUDGET=cpu``;
  results/cpu/RESULTS.md has the measured time). A higher rate with warm-up, cosine decay and
  gradient clipping; why: ``tofg_model/models/README.md``, Learning. TOFG-GAT's ~0.22 s per
  training sample on this CPU is what limits the epochs.
- ``converge``: the ``cpu`` settings with the rate halved at each epoch that does not improve the
  validation loss (``plateau``), run until it has not improved for 3 epochs (at most 30): where the
  models have converged, not where a time budget stopped them. Hours per seed for TOFG-GAT on a
  2-core machine. Cosine decay over the cap, its first form, left a run that stopped early at a
  high rate: on one world TOFG-GAT stopped at epoch 7 with a validation ADE of 2.48 m at half the
  rate, where the 3-epoch ``cpu`` budget, annealed to 0, reached 2.08 m.
- ``smoke``: one short epoch, for tests and for checking that a pipeline runs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Budget:
    """The training settings a budget names (fields of ``TrainConfig``)."""

    epochs: int
    lr: float
    batch_size: int
    schedule: str
    warmup_steps: int
    grad_clip_norm: float
    patience: int = 0  # epochs without a better validation loss before a run stops (0: never early)

    def settings(self) -> dict[str, object]:
        """The budget as ``TrainConfig`` keyword arguments."""
        return asdict(self)


BUDGETS: dict[str, Budget] = {
    "paper": Budget(epochs=60, lr=1e-5, batch_size=3, schedule="constant", warmup_steps=0, grad_clip_norm=0.0),
    "cpu": Budget(epochs=3, lr=1e-3, batch_size=16, schedule="cosine", warmup_steps=50, grad_clip_norm=5.0),
    # the cpu budget's settings, the rate halved at each epoch without a better validation loss,
    # until there has been none for 3 epochs (at most 30)
    "converge": Budget(epochs=30, lr=1e-3, batch_size=16, schedule="plateau", warmup_steps=50, grad_clip_norm=5.0,
                       patience=3),
    "smoke": Budget(epochs=1, lr=1e-3, batch_size=4, schedule="constant", warmup_steps=0, grad_clip_norm=5.0),
}


def budget(name: str) -> Budget:
    """The budget called ``name``."""
    if name not in BUDGETS:
        raise ValueError(f"unknown budget {name!r}; choose one of {', '.join(BUDGETS)}")
    return BUDGETS[name]
