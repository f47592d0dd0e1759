"""What every registered model shares: built from its default or a saved config dict, unknown
keys refused naming them, unknown model names refused."""

from __future__ import annotations

import json

import pytest

from tofg_model.models import MODELS, build_model


# how each model's config errors name it
LABELS = {"tofg-gat": "TOFG-GAT", "lanegcn": "LaneGCN", "lanegcn-a2a-first": "LaneGCN", "hivt": "HiVT",
          "mmtransformer": "mmTransformer"}


def test_every_registered_model_is_covered():
    assert sorted(MODELS) == sorted(LABELS)


@pytest.mark.parametrize("name", sorted(LABELS))
def test_a_saved_config_rebuilds_the_same_model(name):
    model = build_model(name)
    saved = json.loads(json.dumps(model.config.to_dict()))  # as a checkpoint stores it
    rebuilt = build_model(name, saved)
    assert type(rebuilt) is type(model) and rebuilt.config == model.config
    assert type(model.config).from_dict(saved) == model.config
    with pytest.raises(ValueError, match=f"^unknown {LABELS[name]} config keys: bogus$"):
        build_model(name, {**saved, "bogus": 1})


def test_an_unknown_model_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="unknown model 'gat'; choose one of constant-turn-rate, constant-velocity, hivt, lanegcn"):
        build_model("gat")
