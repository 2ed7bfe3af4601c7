"""torch's intra-op thread count for a block of torch work, restored afterwards, and the seeds torch takes (torch
is imported lazily: the package needs it only to train networks and to build an SB3 policy)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["TORCH_MAX_SEED", "torch_threads"]

#: The largest seed ``torch.Generator.manual_seed`` takes: the networks' training seeds are 0 .. this.
TORCH_MAX_SEED = 2**64 - 1


@contextmanager
def torch_threads(threads: int | None = 1) -> Iterator[int]:
    """Run the block with ``threads`` torch threads (None: 1) and yield the count in force; the previous count is
    restored on exit. One thread suits the package's small networks: on a 2-core machine it measured faster
    than two, and a torch op run on several threads leaves OpenMP workers spinning for a while after it, which
    takes a core from the compiled kernels that follow (a PPO agent's first lab probes, docs/performance.md)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads or 1))
    try:
        yield torch.get_num_threads()
    finally:
        torch.set_num_threads(previous)
