"""Set-up of a simulation process (the main one or a worker): headless, one compute thread.

Results must not depend on how many workers run them, so every process that simulates or
predicts uses one torch/BLAS thread; rendering is headless (no display on workers/CI).
"""
from __future__ import annotations

import os


def fix_threads() -> None:
    """One torch/BLAS thread in this process, headless SDL and matplotlib."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
