"""The lights counterfactual: every lit light recoloured exactly, nothing else touched, and the
shift of a model's end point measured as it is."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from tofg_data.tofg.sample import FEATURE, LANE_FEATURES
from tofg_model.data.batch import collate
from tofg_model.diagnostics.lights import light_sensitivity, relit
from tofg_model.models import build_model

LANE = {name: i for i, name in enumerate(LANE_FEATURES)}
LIT = ("tl_red", "tl_yellow", "tl_green")


class GreenCounter(nn.Module):
    """Predicts an end point ``count`` metres ahead: the sample's TOFG nodes showing green."""

    def forward(self, batch):
        out = torch.zeros(batch.num_samples, 12, 3, dtype=torch.float64)
        out[:, -1, 0] = per_sample(batch, batch.x[:, FEATURE["tl_green"]] > 0.5)
        return out


def with_lights(samples):
    """``samples`` collated, with lights put on every 7th node and every 5th lane node (the small
    test worlds' crops hold no signalised lane): red, yellow, green in turn."""
    batch = collate(samples)
    for rows, index, step in ((batch.x, FEATURE, 7), (batch.lane_features, LANE, 5)):
        for k, name in enumerate(LIT):
            chosen = torch.arange(k * step, len(rows), 3 * step)
            rows[chosen, index["tl_none"]] = 0.0
            rows[chosen, index[name]] = 1.0
    return batch


def per_sample(batch, node_flags):
    """How many of each sample's nodes are flagged."""
    return torch.zeros(batch.num_samples, dtype=torch.float64).index_add(0, batch.batch, node_flags.double())


@pytest.mark.parametrize("colour", ["green", "red"])
def test_every_lit_light_shows_the_colour_and_nothing_else_changes(eight_samples, colour):
    batch = with_lights(eight_samples)
    after = relit(batch, colour)
    for before_rows, after_rows, index in ((batch.x, after.x, FEATURE), (batch.lane_features, after.lane_features, LANE)):
        lit = before_rows[:, [index[n] for n in LIT]].amax(1) > 0.5
        assert lit.any() and (~lit).any()  # the samples hold lights and lanes without one
        for name in LIT:
            assert torch.equal(after_rows[lit, index[name]], torch.full((int(lit.sum()),), float(name == f"tl_{colour}")))
        assert torch.equal(after_rows[~lit], before_rows[~lit])
        others = [i for i in range(before_rows.shape[1]) if i not in [index[n] for n in LIT]]
        assert torch.equal(after_rows[:, others], before_rows[:, others])
    assert torch.equal(after.edge_index, batch.edge_index) and torch.equal(after.agent_history, batch.agent_history)
    assert torch.equal(batch.x, with_lights(eight_samples).x)  # the batch itself is left as it was


def test_the_shift_is_what_the_recolouring_adds_and_zero_for_a_model_blind_to_lights(eight_samples):
    batches = [with_lights(eight_samples[:4]), with_lights(eight_samples[4:])]
    green, red = light_sensitivity(GreenCounter(), batches)
    lit_nodes = torch.cat([per_sample(b, b.x[:, [FEATURE[n] for n in LIT]].amax(1) > 0.5) for b in batches])
    green_nodes = torch.cat([per_sample(b, b.x[:, FEATURE["tl_green"]] > 0.5) for b in batches])
    to_green, to_red = lit_nodes - green_nodes, green_nodes  # to red: every green goes, none comes
    assert (green.colour, red.colour) == ("green", "red")
    assert green.shift_m_mean == pytest.approx(float(to_green.mean()), abs=1e-12) and green.shift_m_mean > 0
    assert green.shift_m_max == pytest.approx(float(to_green.max()), abs=1e-12)
    assert red.shift_m_mean == pytest.approx(float(to_red.mean()), abs=1e-12)
    for light in light_sensitivity(build_model("constant-velocity"), batches):
        assert light.shift_m_mean == 0.0 and light.shift_m_max == 0.0
        assert light.standing_travel_m == light.standing_travel_m_as_is or light.standing == 0


def test_an_unknown_colour_is_refused(eight_samples):
    with pytest.raises(ValueError, match="colour must be one of"):
        relit(collate(eight_samples[:1]), "blue")
