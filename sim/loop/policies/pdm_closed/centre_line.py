"""The centre line PDM-Closed's proposals follow (tuplan_garage's PDMPath): the window of the ego's
lane continued along its route, extended straight beyond the route's end, with arc length, unit
tangents and speed limits; proposals are shifted along its left normal.

Where two of highway-env's lanes meet at an angle (the roundabout's entries join the ring at up to
63 degrees, where nuPlan's lane connectors are smooth), the line's vertices within
KINK_BLEND_M of the kink are moved towards a moving average of the line (KINK_AVERAGE_HALF_M
either side, applied twice), fully within KINK_FULL_M and fading out linearly beyond
(`round_kinks`): the rear axle, which the tracker keeps on the line, could not follow the kink
(a 63 degree turn within a metre). Curves up to highway-env's tightest lane (the intersection's
9 m right turns, 0.11 rad per metre) are left as they are.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motion.angles import wrap_angle
from motion.polyline import nearest_segment, nearest_segment_among, polyline_arclength

#: Centre lines are extended straight this far beyond the route's end [m], so proposals never run out.
LINE_EXTENSION_M = 60.0
#: Consecutive points closer than this are one point [m].
DISTINCT_POINTS_M = 1e-9
#: A vertex whose two segments differ in heading by more than this is a kink [rad].
KINK_TURN_RAD = 0.25
#: The kinks' rounding: the moving average's half width, the reach of the full and of the faded blend [m].
KINK_AVERAGE_HALF_M = 5.0
KINK_FULL_M = 10.0
KINK_BLEND_M = 15.0
#: The nearest-segment search: segments per block, and the room kept on the blocks' distance bounds [m].
SEGMENTS_PER_BLOCK = 8
BLOCK_BOUND_MARGIN_M = 1e-6


def _moving_average(points: np.ndarray, half: int) -> np.ndarray:
    """Points [W, 2] averaged over +-half neighbours (the ends repeated)."""
    padded = np.concatenate([np.repeat(points[:1], half, 0), points, np.repeat(points[-1:], half, 0)])
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    return np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], axis=1)


def round_kinks(points: np.ndarray) -> np.ndarray:
    """The polyline points [W, 2] (no repeated points) with its kinks rounded (see the module docstring)."""
    seg = np.diff(points, axis=0)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(wrap_angle(np.diff(heading)))  # at the interior vertices 1 .. W - 2
    kinks = np.flatnonzero(turn > KINK_TURN_RAD) + 1
    if len(kinks) == 0:
        return points
    s = polyline_arclength(points)
    spacing = float(s[-1]) / (len(points) - 1)
    half = max(1, int(round(KINK_AVERAGE_HALF_M / spacing)))
    smooth = _moving_average(_moving_average(points, half), half)
    distance = np.abs(s[:, None] - s[kinks][None]).min(axis=1)  # [W] to the nearest kink
    weight = np.clip((KINK_BLEND_M - distance) / (KINK_BLEND_M - KINK_FULL_M), 0.0, 1.0)[:, None]
    return weight * smooth + (1.0 - weight) * points


@dataclass
class SegmentBlocks:
    """A polyline's segments in blocks of SEGMENTS_PER_BLOCK consecutive ones, each within a circle
    (centres [b, 2], radii [b]), so a point's nearest segment is searched only in the blocks that can
    hold it: a block whose circle lies farther than some block's circle reaches cannot."""

    points: np.ndarray  #: [W, 2] the polyline
    centre: np.ndarray
    radius: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray) -> "SegmentBlocks":
        starts = np.arange(0, len(points) - 1, SEGMENTS_PER_BLOCK)
        centre, radius = np.empty((len(starts), 2)), np.empty(len(starts))
        for b, i in enumerate(starts):
            vertices = points[i:i + SEGMENTS_PER_BLOCK + 1]
            centre[b] = 0.5 * (vertices.min(0) + vertices.max(0))
            radius[b] = np.hypot(*(vertices - centre[b]).T).max()
        return cls(points=points, centre=centre, radius=radius)

    def nearest(self, points: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """motion.polyline.nearest_segment of points [n, 2] on the segments lo .. hi - 1, the same
        index and fraction (each segment's distance computed as it computes it, the first of equal
        distances taken), from the blocks that can hold the nearest one."""
        B = SEGMENTS_PER_BLOCK
        first, last = -(-lo // B), hi // B  # the blocks wholly within the segments
        if len(points) == 0 or last <= first:
            i, frac = nearest_segment(self.points[lo:hi + 1], points)
            return lo + i, frac
        reach = np.hypot(points[:, None, 0] - self.centre[None, :, 0], points[:, None, 1] - self.centre[None, :, 1])
        bound = (reach[:, first:last] + self.radius[first:last]).min(1)  # [n] no farther than this
        blocks = np.arange(len(self.radius))
        can = (reach - self.radius <= bound[:, None] + BLOCK_BOUND_MARGIN_M) & (blocks >= lo // B) & \
            (blocks <= (hi - 1) // B)
        width = int(can.sum(1).max())
        if width * B >= hi - lo:
            i, frac = nearest_segment(self.points[lo:hi + 1], points)
            return lo + i, frac
        chosen = np.sort(np.where(can, blocks, len(blocks)), axis=1)[:, :width]  # [n, width] ascending
        seg = (chosen[:, :, None] * B + np.arange(B)).reshape(len(points), -1)  # [n, width B]
        valid = (seg >= lo) & (seg < hi)
        seg = np.where(valid, seg, lo)
        return nearest_segment_among(self.points, points, seg, valid)


@dataclass
class CentreLine:
    """A polyline (points [W, 2]) with arc length, unit segment tangents and speed limits; lateral
    offsets are along the left normal (-t_y, t_x)."""

    points: np.ndarray
    arclength: np.ndarray  #: [W]
    tangent: np.ndarray  #: [W, 2] of the segment starting at each point (last: the previous one's)
    speed_limit: np.ndarray  #: [W]
    blocks: SegmentBlocks | None = field(default=None, repr=False, compare=False)  #: built on the first projection

    @classmethod
    def build(cls, points: np.ndarray, speed_limit: np.ndarray, extension: float = LINE_EXTENSION_M,
              rounded: bool = True) -> "CentreLine":
        """The line through points [W, 2] with speed limits [W] [m/s], repeated points dropped, its
        kinks rounded (`rounded`, `round_kinks`), extended `extension` m straight beyond its last point."""
        pts = np.asarray(points, np.float64)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > DISTINCT_POINTS_M])
        pts, limit = pts[keep], np.asarray(speed_limit, np.float64)[keep]
        if len(pts) < 2:
            raise ValueError(f"PDM centre line needs >= 2 distinct points, got {len(pts)}")
        if rounded and len(pts) > 2:
            pts = round_kinks(pts)
        if extension > 0:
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
        if self.blocks is None:
            self.blocks = SegmentBlocks.of(self.points)
        i, frac = self.blocks.nearest(flat, lo, hi)  # [n] nearest segment, fraction along it
        s = self.arclength[i] + frac * (self.arclength[i + 1] - self.arclength[i])
        tan = self.tangent[i]
        r = flat - self.points[i]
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

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """The direction [...] [rad] of the segment at arc lengths s [...]."""
        i = np.clip(np.searchsorted(self.arclength, np.asarray(s), side="right") - 1, 0, len(self.tangent) - 1)
        return np.arctan2(self.tangent[i, 1], self.tangent[i, 0])

    def shifted(self, offset: float) -> "CentreLine":
        """This line shifted by `offset` [m] along its left normal (tuplan_garage's parallel path), as a line
        of its own (its own arc length); the line itself for offset 0."""
        if offset == 0.0:
            return self
        return CentreLine.build(self.at(self.arclength, np.full(len(self.arclength), offset)), self.speed_limit,
                                extension=0.0, rounded=False)

    def limit_at(self, s: np.ndarray) -> np.ndarray:
        """The speed limit [...] [m/s] at arc lengths s [...]."""
        return np.interp(s, self.arclength, self.speed_limit)
