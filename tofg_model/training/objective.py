"""What a model trains on, as one module: DDP wraps it whole, so every parameter the loss touches
takes part in the gradient exchange (a multi-mode model's confidence head included)."""

from __future__ import annotations

from torch import Tensor, nn

from tofg_model.data.batch import TofgBatch
from tofg_model.loss import imitation_loss


class TrainingObjective(nn.Module):
    """The imitation loss of ``model(batch)``, or the model's own ``training_loss(batch,
    heading_weight)`` where it has one (mmTransformer: the best proposal plus its confidence)."""

    def __init__(self, model: nn.Module, heading_weight: float) -> None:
        super().__init__()
        self.model = model
        self.heading_weight = heading_weight

    def forward(self, batch: TofgBatch) -> Tensor:
        own = getattr(self.model, "training_loss", None)
        if own is not None:
            return own(batch, self.heading_weight)
        return imitation_loss(self.model(batch), batch.target, self.heading_weight)
