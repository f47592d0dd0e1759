"""Parameter counts: in all, and per part of a model (the tables of the models' READMEs and
``python -m tofg_model.models.<model>``)."""

from __future__ import annotations

from torch import nn


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters of ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def parameters_by_part(model: nn.Module, parts: dict[str, tuple[str, ...]] | None = None) -> dict[str, int]:
    """Parameters per part and in all (``total``): a part is a group of the model's top-level
    modules (``parts``: part -> module names); without ``parts`` each top-level module is one."""
    owner = {module: part for part, modules in (parts or {}).items() for module in modules}
    counts = dict.fromkeys(parts or {}, 0)
    for name, p in model.named_parameters():
        top = name.split(".")[0]
        part = owner[top] if parts else top
        counts[part] = counts.get(part, 0) + p.numel()
    counts["total"] = sum(counts.values())
    return counts
