"""How big a model a config asks for, decided before anything is built: a config from a checkpoint
or ``--model-config`` is someone else's input, and building even on torch's "meta" device (which
allocates nothing) takes time per module: 100,000 graph layers of width 1 took 60 s to a
MemoryError. So the settings that repeat modules (depths, and the length of tuple settings, which
``ModelConfig.from_dict`` bounds) are checked first, here; then a meta build, at most
``MAX_DEPTH`` modules deep per setting and so fast, counts the parameters exactly
(``checkpoint.MAX_PARAMETERS`` bounds them)."""

from __future__ import annotations

from typing import Any

# the most blocks any one depth setting may ask for: 16 times the deepest of the paper's models
MAX_DEPTH = 64
# per registered model: the settings that each add that many blocks (widths only size tensors,
# which a meta build does not allocate). A new depth setting belongs here.
DEPTHS: dict[str, tuple[str, ...]] = {
    "tofg-gat": ("embed_layers", "graph_layers", "decoder_layers"),
    "lanegcn": ("actor_blocks", "map_blocks", "attention_layers"),
    "lanegcn-a2a-first": ("actor_blocks", "map_blocks", "attention_layers"),
    "hivt": ("temporal_layers", "global_layers"),
    "mmtransformer": ("motion_encoder_layers", "motion_decoder_layers", "lane_encoder_layers",
                      "lane_decoder_layers", "social_layers", "subgraph_layers"),
}


def check_depths(name: str, config: dict[str, Any] | None) -> None:
    """``ValueError`` naming the setting if ``config`` asks model ``name`` for more than
    ``MAX_DEPTH`` blocks of one kind (a value that is not an int is left to the config's own
    checks, which name it)."""
    for key in DEPTHS.get(name, ()):
        value = (config or {}).get(key)
        if isinstance(value, int) and not isinstance(value, bool) and value > MAX_DEPTH:
            raise ValueError(f"{key} is {value}; a model may have at most {MAX_DEPTH} (model {name!r})")
