"""The centre line PDM-Closed's proposals follow (tuplan_garage's PDMPath): the window of the ego's
lane continued along its route, extended straight beyond the route's end, with arc length, unit
tangents and speed limits; proposals are shifted along its left normal."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.polyline import polyline_arclength, project_on_segments

#: Centre lines are extended straight this far beyond the route's end [m], so proposals never run out.
LINE_EXTENSION_M = 60.0
#: Consecutive points closer than this are one point [m].
DISTINCT_POINTS_M = 1e-9


@dataclass
class CentreLine:
    """A polyline (points [W, 2]) with arc length, unit segment tangents and speed limits; lateral
    offsets are along the left normal (-t_y, t_x)."""

    points: np.ndarray
    arclength: np.ndarray  #: [W]
    tangent: np.ndarray  #: [W, 2] of the segment starting at each point (last: the previous one's)
    speed_limit: np.ndarray  #: [W]

    @classmethod
    def build(cls, points: np.ndarray, speed_limit: np.ndarray, extension: float = LINE_EXTENSION_M) -> "CentreLine":
        """The line through points [W, 2] with speed limits [W] [m/s], repeated points dropped,
        extended `extension` m straight beyond its last point."""
        pts = np.asarray(points, np.float64)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > DISTINCT_POINTS_M])
        pts, limit = pts[keep], np.asarray(speed_limit, np.float64)[keep]
        if len(pts) < 2:
            raise ValueError(f"PDM centre line needs >= 2 distinct points, got {len(pts)}")
        end_dir = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
        pts = np.vstack([pts, pts[-1] + extension * end_dir])
        limit = np.append(limit, limit[-1])
        seg = np.diff(pts, axis=0)
        tangent = seg / np.linalg.norm(seg, axis=1)[:, None]
        return cls(points=pts, arclength=polyline_arclength(pts), tangent=np.vstack([tangent, tangent[-1:]]),
                   speed_limit=limit)

    def project(self, xy: np.ndarray, s_range: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(arc length, signed lateral offset, + to the left normal) of points xy [..., 2]; with
        `s_range` only the segments overlapping that arc-length interval are searched."""
        xy = np.asarray(xy, np.float64)
        flat = xy.reshape(-1, 2)
        lo, hi = 0, len(self.points) - 1
        if s_range is not None:
            lo = max(0, int(np.searchsorted(self.arclength, s_range[0], side="right")) - 1)
            hi = min(hi, max(lo + 1, int(np.searchsorted(self.arclength, s_range[1]))))
        p0, seg = self.points[lo:hi], np.diff(self.points[lo:hi + 1], axis=0)  # [w, 2]
        seg_len = self.arclength[lo + 1:hi + 1] - self.arclength[lo:hi]  # [w]
        t, distance = project_on_segments(flat[:, None, :], p0[None], seg[None])  # [n, w]
        i = np.argmin(distance, axis=1)  # [n] nearest segment
        rows = np.arange(len(flat))
        s = self.arclength[lo + i] + t[rows, i] * seg_len[i]
        tan = seg[i] / seg_len[i, None]
        r = flat - p0[i]
        lateral = tan[:, 0] * r[:, 1] - tan[:, 1] * r[:, 0]
        return s.reshape(xy.shape[:-1]), lateral.reshape(xy.shape[:-1])

    def at(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Points [..., 2] at arc length s [...] shifted by `offset` [...] along the left normal."""
        s = np.clip(s, 0.0, self.arclength[-1])
        x = np.interp(s, self.arclength, self.points[:, 0])
        y = np.interp(s, self.arclength, self.points[:, 1])
        i = np.clip(np.searchsorted(self.arclength, s, side="right") - 1, 0, len(self.tangent) - 1)
        tx, ty = self.tangent[i, 0], self.tangent[i, 1]
        return np.stack([x - offset * ty, y + offset * tx], axis=-1)

    def limit_at(self, s: np.ndarray) -> np.ndarray:
        """The speed limit [...] [m/s] at arc lengths s [...]."""
        return np.interp(s, self.arclength, self.speed_limit)
