"""docs/adding-a-policy.md's worked example runs as written: its Python blocks, in order, write a
policy, register it, build it and drive a short episode with it; its experiment file names the
new policy and is read as `--experiment` reads it."""
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DOCUMENT = ROOT / "docs" / "adding-a-policy.md"
#: A fenced Python block: the code between ```python and the closing fence.
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)
#: A fenced TOML block: the example's experiment file.
TOML_BLOCK = re.compile(r"^```toml\n(.*?)^```$", re.MULTILINE | re.DOTALL)
#: The name the example registers its policy under.
EXAMPLE_POLICY = "pure-pursuit"


def example_code() -> str:
    blocks = PYTHON_BLOCK.findall(DOCUMENT.read_text(encoding="utf-8"))
    assert len(blocks) >= 3, f"{DOCUMENT.name}: expected the write / register / run blocks, found {len(blocks)}"
    return "\n".join(blocks)


def example_experiment() -> str:
    blocks = TOML_BLOCK.findall(DOCUMENT.read_text(encoding="utf-8"))
    assert len(blocks) == 1, f"{DOCUMENT.name}: expected one experiment file, found {len(blocks)}"
    return blocks[0]


def test_the_worked_example_registers_its_policy_and_drives_an_episode():
    from sim.evaluation.experiment_file import parse_experiment_text
    from sim.loop.policies.registry import REGISTRY

    namespace: dict = {"__name__": "adding_a_policy_example"}
    try:
        exec(compile(example_code(), str(DOCUMENT), "exec"), namespace)
        assert REGISTRY[EXAMPLE_POLICY].description
        log, metrics = namespace["log"], namespace["metrics"]
        experiment = parse_experiment_text(example_experiment(), str(DOCUMENT))  # names the new policy
    finally:
        REGISTRY.pop(EXAMPLE_POLICY, None)

    assert log.meta["policy"] == EXAMPLE_POLICY
    active = np.asarray(log["policy_active"], bool)
    assert active.any(), "the policy never took over"
    decided = active[:-1]  # the last state is where the episode ended: no decision follows it
    driven = np.asarray(log["ego_control"])[:-1][decided]
    assert len(driven) > 0 and np.isfinite(driven).all(), "a step the policy drove has no control"
    assert metrics["progress_m"] > 0
    assert experiment.primary == EXAMPLE_POLICY
