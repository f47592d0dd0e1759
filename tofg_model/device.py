"""What a training run will run on: torch build, threads, accelerators."""

from __future__ import annotations


def describe_device() -> dict[str, str]:
    """Torch version, CPU threads, TOFG-GAT's fused CPU edge kernel (built, or why not) and the CUDA
    devices visible, as printable strings."""
    import torch

    from tofg_model.models import edge_kernel

    info = {
        "torch": torch.__version__,
        "cpu threads": str(torch.get_num_threads()),
        "fused edge kernel": "built" if edge_kernel.available() else f"unavailable: {edge_kernel.unavailable_reason()}",
        "cuda available": str(torch.cuda.is_available()),
    }
    for i in range(torch.cuda.device_count()):
        props = torch.cuda.get_device_properties(i)
        info[f"cuda:{i}"] = f"{props.name}, {props.total_memory / 2**30:.1f} GiB"
    return info
