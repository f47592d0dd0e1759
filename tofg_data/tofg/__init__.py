"""The TOFG representation (docs/TOFG_SPEC.md): per-map static segments and edges, per-sample occupancy,
flow, interaction and temporal edges, materialised as named tensors."""
