"""What a model's forward pass does inside, recorded without changing it: which ReLU units ever
fire (a dead unit is one that is never positive on any row of any sample), and the mean row norm
of what each top-level part (and each item of a ``ModuleList`` part, e.g. every graph layer)
outputs.

ReLUs are caught wherever they are called, as modules (``nn.ReLU``) or as functions
(``torch.relu``, ``F.relu``, ``Tensor.relu_``), by a ``TorchFunctionMode``; each call site is named
by the innermost module running it and the call's order inside that module, so
``graph.2 relu#0`` is the first ReLU of graph layer 2 (for TOFG-GAT, the phi of eq. 1 over its
edges: run the torch form of the layer, ``edge_kernel="torch"``, so that it is visible)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.overrides import TorchFunctionMode

ROOT = "(model)"  # the name of ReLUs the model's own forward calls
_RELUS = {torch.relu, torch.relu_, torch.nn.functional.relu, Tensor.relu, Tensor.relu_}


@dataclass(frozen=True)
class ReluSite:
    """One ReLU call site: ``units`` channels, ``dead`` of them never positive, over ``rows`` rows."""

    name: str
    units: int
    dead: int
    rows: int

    @property
    def dead_share(self) -> float:
        return self.dead / self.units if self.units else 0.0


class _ReluMode(TorchFunctionMode):
    def __init__(self, recorder: ActivationRecorder) -> None:
        super().__init__()
        self.recorder = recorder

    def __torch_function__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if func in _RELUS and isinstance(out, Tensor):
            self.recorder._relu(out)
        return out


class ActivationRecorder:
    """``with ActivationRecorder(model) as rec: model(batch)`` (any number of calls), then
    ``rec.relu_sites()`` and ``rec.part_norms()``. Channels are the last axis, or axis 1 under a
    module that holds a ``Conv1d`` (its outputs are (B, C, L))."""

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self._stack: list[str] = []
        self._calls: dict[str, int] = defaultdict(int)
        self._fired: dict[str, Tensor] = {}
        self._rows: dict[str, int] = defaultdict(int)
        self._norm_sums: dict[str, float] = defaultdict(float)
        self._norm_rows: dict[str, int] = defaultdict(int)
        self._channel_axis1 = {name for name, m in model.named_modules()
                               if any(isinstance(c, nn.Conv1d) for c in m.children())}
        self._handles: list = []
        self._mode = _ReluMode(self)

    def parts(self) -> list[str]:
        """The modules whose output norms are recorded: each top-level child, each item of a
        top-level ``ModuleList`` instead of the list."""
        names = []
        for name, child in self.model.named_children():
            if isinstance(child, nn.ModuleList):
                names += [f"{name}.{i}" for i in range(len(child))]
            else:
                names.append(name)
        return names

    def __enter__(self) -> ActivationRecorder:
        watched = set(self.parts())
        for name, module in self.model.named_modules():
            name = name or ROOT
            self._handles.append(module.register_forward_pre_hook(self._enter(name)))
            self._handles.append(module.register_forward_hook(self._leave(name, name in watched)))
        self._mode.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._mode.__exit__(*exc)
        for handle in self._handles:
            handle.remove()
        self._handles.clear()

    def _enter(self, name: str):
        def hook(module: nn.Module, args: tuple) -> None:
            self._stack.append(name)
            self._calls[name] = 0
        return hook

    def _leave(self, name: str, watched: bool):
        def hook(module: nn.Module, args: tuple, out: object) -> None:
            self._stack.pop()
            if watched:
                first = out[0] if isinstance(out, tuple) else out
                if isinstance(first, Tensor) and first.dim() >= 2 and first.is_floating_point():
                    rows = first.detach().flatten(0, -2)
                    self._norm_sums[name] += torch.linalg.vector_norm(rows.double(), dim=1).sum().item()
                    self._norm_rows[name] += rows.shape[0]
        return hook

    def _relu(self, out: Tensor) -> None:
        owner = self._stack[-1] if self._stack else ROOT
        site = f"{owner} relu#{self._calls[owner]}"
        self._calls[owner] += 1
        values = out.detach()
        if values.dim() == 3 and {owner, owner.rsplit(".", 1)[0]} & self._channel_axis1:
            values = values.transpose(1, 2)
        values = values.reshape(-1, values.shape[-1]) if values.dim() else values.reshape(1, 1)
        fired = (values > 0).any(dim=0)
        self._fired[site] = fired | self._fired[site] if site in self._fired else fired
        self._rows[site] += values.shape[0]

    def relu_sites(self) -> list[ReluSite]:
        """Every ReLU call site seen, in the order first seen."""
        return [ReluSite(site, int(fired.numel()), int((~fired).sum()), self._rows[site])
                for site, fired in self._fired.items()]

    def part_norms(self) -> dict[str, float]:
        """Mean L2 norm of the output rows of each part, in ``parts()`` order (parts not run are left out)."""
        return {name: self._norm_sums[name] / self._norm_rows[name] for name in self.parts() if self._norm_rows[name]}
