"""``tofg-model diagnose``'s parts: dead units and norms counted exactly on hand-built layers, the
probe on data of known answer, and the conditioning of the default TOFG-GAT at initialisation on
real samples (kept from regressing: attention entropy and norm growth per graph layer)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from tofg_model.data.batch import collate
from tofg_model.diagnostics.activations import ActivationRecorder
from tofg_model.diagnostics.diagnose import diagnose
from tofg_model.diagnostics.probes import probe_r2
from tofg_model.models.tofg_gat import TofgGat, TofgGatConfig
from tests.model.conftest import TINY_CONFIGS


class _Hand(nn.Module):
    """Three units: the first copies x0, the second is always negative (dead), the third copies x1;
    then a Sequential with an nn.ReLU whose second unit is dead too."""

    def __init__(self) -> None:
        super().__init__()
        self.a = nn.Linear(2, 3)
        self.b = nn.Sequential(nn.Linear(3, 2), nn.ReLU())
        with torch.no_grad():
            self.a.weight.copy_(torch.tensor([[1.0, 0.0], [-1.0, -1.0], [0.0, 1.0]]))
            self.a.bias.copy_(torch.tensor([0.0, -1.0, 0.0]))
            self.b[0].weight.copy_(torch.tensor([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))
            self.b[0].bias.copy_(torch.tensor([0.0, -2.0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.b(torch.relu(self.a(x)))


def test_dead_units_and_norms_of_a_hand_built_net():
    net = _Hand()
    x = torch.tensor([[1.0, 2.0], [3.0, 0.0]])  # both coordinates >= 0
    with ActivationRecorder(net) as recorder:
        net(x[:1])
        net(x[1:])
    sites = {s.name: (s.units, s.dead, s.rows) for s in recorder.relu_sites()}
    assert sites == {"(model) relu#0": (3, 1, 2), "b.1 relu#0": (2, 1, 2)}
    # a's rows: (1, -4, 2) and (3, -4, 0); b's after its ReLU: (3, 0) and (3, 0)
    norms = recorder.part_norms()
    assert norms["a"] == pytest.approx((math.sqrt(21) + 5) / 2)
    assert norms["b"] == pytest.approx(3.0)
    net(x)  # outside the recorder nothing is recorded any more
    assert {s.name: s.rows for s in recorder.relu_sites()} == {"(model) relu#0": 2, "b.1 relu#0": 2}


def test_probe_explains_a_linear_target_and_not_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 8))
    y = x @ rng.normal(size=(8, 4)) + 0.01 * rng.normal(size=(300, 4))
    assert probe_r2(x[:200], y[:200], x[200:], y[200:]) > 0.999
    noise = rng.normal(size=(300, 4))
    assert probe_r2(x[:200], noise[:200], x[200:], noise[200:]) < 0.1
    with pytest.raises(ValueError, match="at least 10"):
        probe_r2(x[:5], y[:5], x, y)


def _conditioning(eight_samples, **config: object):
    torch.manual_seed(0)
    model = TofgGat(TofgGatConfig(**config))
    return diagnose("tofg-gat", model, [collate(eight_samples)])


def test_default_tofg_gat_is_well_conditioned_at_initialisation(eight_samples):
    """The issue-22 criteria, at the default width: every head's attention entropy at least half of
    ln(N), and no graph layer growing the mean embedding norm more than 4x."""
    d = _conditioning(eight_samples)
    assert len(d.attention) == 4 and all(h.entropy_mean >= 0.5 for h in d.attention), d.attention
    assert len(d.growth) == 4 and all(g <= 4.0 for g in d.growth.values()), d.growth


def test_the_literal_form_fails_those_criteria(eight_samples):
    """The same check can fail: eq. 1's sum with no normalisation (the form as first built) blows
    the first layer up and saturates the attention."""
    d = _conditioning(eight_samples, aggregation="sum", attention_norm=False, message_init="default",
                      decoder_input="attention", ego_history=False)
    assert max(d.growth.values()) > 4.0 or min(h.entropy_mean for h in d.attention) < 0.5


@pytest.mark.parametrize("name", sorted(TINY_CONFIGS))
def test_diagnose_runs_on_every_model_with_probes_and_gradients(name, eight_samples):
    from tofg_model.models import build_model

    torch.manual_seed(0)
    model = build_model(name, TINY_CONFIGS[name])
    batches = [collate(eight_samples[:4]), collate(eight_samples[4:])]
    fit = [collate(eight_samples)] * 2  # 16 rows: enough for the probe's fit
    d = diagnose(name, model, batches, fit, collate(eight_samples[:4]))
    assert d.samples == 8
    assert d.relu and all(0 <= s.dead <= s.units for s in d.relu)
    assert set(d.gradients) and all(math.isfinite(v) for v in d.gradients.values())
    assert "ego agent_history" in d.probes and "decoder input" in d.probes
    assert (name == "tofg-gat") == bool(d.attention)
    assert [light.colour for light in d.lights] == ["green", "red"] and all(
        math.isfinite(light.shift_m_mean) for light in d.lights)
    if name == "tofg-gat":  # the phi of eq. 1 is visible in each graph layer (the torch form runs)
        assert {f"graph.{i} relu#0" for i in range(4)} <= {s.name for s in d.relu}


def test_diagnose_and_breakdown_refuse_what_they_cannot_run(tmp_path):
    from typer.testing import CliRunner

    from tofg_cli.model import app

    runner = CliRunner()
    both = runner.invoke(app, ["diagnose", "--shards", str(tmp_path), "--model", "tofg-gat", "--checkpoint",
                               str(tmp_path / "best.pt")])
    assert both.exit_code == 2 and "a checkpoint or a model name, not both" in both.output
    unknown = runner.invoke(app, ["breakdown", "--shards", str(tmp_path), "--references", "constant-speed"])
    assert unknown.exit_code == 2 and "--references: unknown constant-speed" in unknown.output
    nothing = runner.invoke(app, ["breakdown", "--shards", str(tmp_path), "--references", "none"])
    assert nothing.exit_code == 2 and "nothing to break down" in nothing.output
