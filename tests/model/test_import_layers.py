"""``tofg_model``'s packages import one way (README.md, Layout): the shared pieces (the top-level
modules, ``models/``, ``data/``) import none of the workflows; ``training/``, ``attention/`` and
``simulation/`` import only the shared pieces; ``diagnostics/`` adds ``training/`` (it diagnoses
the training objective's gradients); ``experiments/`` may import everything. Every import counts,
those inside functions too, so no cycle can hide behind a deferred import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "tofg_model"
SHARED = "shared"
# layer -> the layers it may import besides its own and the shared one
ALLOWED = {
    SHARED: set(),
    "training": set(),
    "attention": set(),
    "simulation": set(),
    "diagnostics": {"training"},
    "experiments": {"training", "attention", "simulation", "diagnostics"},
}


def layer(module: str) -> str:
    """The layer of a dotted ``tofg_model`` module name."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else SHARED


def module_name(path: Path) -> str:
    relative = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = relative.parts[:-1] if relative.name == "__init__" else relative.parts
    return ".".join(parts)


def imported(path: Path) -> set[str]:
    """The ``tofg_model`` modules (or packages) ``path`` imports, anywhere in the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from tofg_model import metrics" imports the module tofg_model.metrics
            found |= {f"tofg_model.{alias.name}" for alias in node.names} if node.module == "tofg_model" \
                else {node.module}
    return {name for name in found if name.split(".")[0] == "tofg_model"}


def upward(path: Path) -> list[str]:
    """The imports of ``path`` that point at a layer it may not import."""
    own = layer(module_name(path))
    allowed = ALLOWED[own] | {own, SHARED}
    return sorted(name for name in imported(path) if layer(name) not in allowed)


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_layer_is_a_package_that_exists():
    assert all((PACKAGE / name / "__init__.py").is_file() for name in ALLOWED if name != SHARED)


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_no_module_imports_a_layer_above_its_own(path):
    assert not upward(path), f"{path.relative_to(PACKAGE.parent)} imports {upward(path)}"


def test_the_check_catches_an_upward_import(tmp_path, monkeypatch):
    fake = PACKAGE / "checkpoint.py"
    monkeypatch.setattr(Path, "read_text", lambda self, encoding=None: (
        "from tofg_model import metrics\n\ndef f():\n    from tofg_model.training.budget import BUDGETS\n"
        "    import tofg_model.experiments.compare\n"))
    assert upward(fake) == ["tofg_model.experiments.compare", "tofg_model.training.budget"]
