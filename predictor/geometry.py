"""Frames and rotations (paper Sec. 3.2): each agent's local frame is centred on its last
observed position and rotated by its heading theta_i; `rotate(v, R)` gives R_i^T v."""
from __future__ import annotations

import torch

#: [m] below this displacement between the last two valid steps the heading comes from
#: `agent_heading` instead (a standing vehicle has no direction of motion).
MIN_HEADING_DISPLACEMENT = 0.05


def rotation_matrices(theta: torch.Tensor) -> torch.Tensor:
    """theta [...] -> R [..., 2, 2] with `v @ R` = R_theta^T v (world -> local)."""
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def rotate(v: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """v [E, ..., 2] rotated into the frames rot [E, 2, 2] (world -> local)."""
    if v.dim() == 2:
        return torch.bmm(v.unsqueeze(1), rot).squeeze(1)
    shape = v.shape
    return torch.bmm(v.reshape(shape[0], -1, 2), rot).reshape(shape)


def unrotate(v: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """Inverse of `rotate`: local -> world, v [E, ..., 2], rot [E, 2, 2]."""
    return rotate(v, rot.transpose(-1, -2))


def agent_headings(pos: torch.Tensor, valid: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """theta_i [N] from the last two valid history steps (pos [N, H, 2], valid [N, H]).

    Falls back to the recorded heading at the last valid step when the displacement is
    shorter than MIN_HEADING_DISPLACEMENT or fewer than two steps are valid; 0 if none.
    """
    n, h = valid.shape
    steps = torch.arange(h, device=pos.device).expand(n, h)
    last = torch.where(valid, steps, -1).amax(1)
    prev = torch.where(valid & (steps < last.unsqueeze(1)), steps, -1).amax(1)
    rows = torch.arange(n, device=pos.device)
    d = pos[rows, last.clamp_min(0)] - pos[rows, prev.clamp_min(0)]
    from_motion = torch.atan2(d[:, 1], d[:, 0])
    recorded = heading[rows, last.clamp_min(0)]
    use_motion = (prev >= 0) & (d.norm(dim=-1) >= MIN_HEADING_DISPLACEMENT)
    theta = torch.where(use_motion, from_motion, recorded)
    return torch.where(last >= 0, theta, torch.zeros_like(theta))
