"""What a training run will run on: torch build, threads, accelerators."""

from __future__ import annotations


def describe_device() -> dict[str, str]:
    """Torch version, CPU threads and the CUDA devices visible, as printable strings."""
    import torch

    info = {
        "torch": torch.__version__,
        "cpu threads": str(torch.get_num_threads()),
        "cuda available": str(torch.cuda.is_available()),
    }
    for i in range(torch.cuda.device_count()):
        props = torch.cuda.get_device_properties(i)
        info[f"cuda:{i}"] = f"{props.name}, {props.total_memory / 2**30:.1f} GiB"
    return info
