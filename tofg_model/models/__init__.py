"""Model registry: ``build_model(name, config)`` for every model trained and evaluated by name, and
for the reference predictors (``REFERENCES``: no parameters, evaluated but never trained).

Each model has ``.config`` (a frozen dataclass with ``to_dict()`` / ``from_dict()``) and
``forward(batch: TofgBatch) -> Tensor (B, 12, 3)``: x, y, yaw (rad, relative to the ego heading at
t0) in the ego frame."""

from __future__ import annotations

from collections.abc import Callable

from torch import nn


def _tofg_gat(config: dict | None) -> nn.Module:
    # imported here so that ``python -m tofg_model.models.tofg_gat`` does not import itself twice
    from tofg_model.models.tofg_gat import TofgGat, TofgGatConfig

    return TofgGat(TofgGatConfig.from_dict(config or {}))


def _hivt(config: dict | None) -> nn.Module:
    from tofg_model.models.hivt import Hivt, HivtConfig

    return Hivt(HivtConfig.from_dict(config or {}))


def _mmtransformer(config: dict | None) -> nn.Module:
    from tofg_model.models.mmtransformer import MmTransformer, MmTransformerConfig

    return MmTransformer(MmTransformerConfig.from_dict(config or {}))


def _lanegcn(name: str) -> Callable[[dict | None], nn.Module]:
    def build(config: dict | None) -> nn.Module:
        from tofg_model.models.lanegcn import BUILDERS

        return BUILDERS[name](config)

    return build


MODELS: dict[str, Callable[[dict | None], nn.Module]] = {
    "tofg-gat": _tofg_gat, "lanegcn": _lanegcn("lanegcn"), "lanegcn-a2a-first": _lanegcn("lanegcn-a2a-first"),
    "hivt": _hivt, "mmtransformer": _mmtransformer,
}


# the models whose forward reads the TOFG tensors (node features, edges, ego nodes); every other model
# and reference predictor reads only the agent histories and the coarse lane graph, so closed loop
# rebuilds only those for them (``build_tofg(with_graph=False)``)
TOFG_READERS = frozenset({"tofg-gat"})


def _reference(name: str) -> Callable[[dict | None], nn.Module]:
    def build(config: dict | None) -> nn.Module:
        from tofg_model.models.reference import build_reference

        return build_reference(name, config)

    return build


# parameter-free predictors (reference.py), in the order tables list them
REFERENCES: dict[str, Callable[[dict | None], nn.Module]] = {
    name: _reference(name) for name in ("constant-velocity", "constant-turn-rate", "stationary")}


def build_model(name: str, config: dict | None = None) -> nn.Module:
    """The model or reference predictor registered as ``name``, built from a config dict (its
    ``config.to_dict()``; missing keys take the defaults, unknown keys are refused)."""
    builders = {**MODELS, **REFERENCES}
    if name not in builders:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(sorted(builders))}")
    return builders[name](config)
