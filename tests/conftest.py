"""Shared test set-up: headless rendering, a fixed small thread count, deterministic torch."""
import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")

try:  # torch is optional for the scenario/planner tests
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
