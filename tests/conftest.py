"""Shared test set-up: headless rendering, a fixed small thread count, deterministic torch, and
an empty planner library cache, so no test silently runs a compiled library a developer built."""
import os
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ["PIOFORMER_SIM_CACHE"] = tempfile.mkdtemp(prefix="pioformer-sim-test-cache-")

try:  # torch is optional for the scenario/planner tests
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
