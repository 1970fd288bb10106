"""The web page's top-down road view as an RGB array, drawn with numpy alone.

The same picture as the page's canvas (``service/web/app.js``, ``drawRoad``): the lanes of the
scenario's geometry (``GET /v1/scenarios/{name}``) in asphalt grey over white markings on a
green ground, the nearby vehicles in grey (the leader amber), the ego green (red in a
collision). A network that fits at 2.5 px/m or more is drawn whole; a long one is followed
around the ego at 5 px/m. SUMO's position is a vehicle's front bumper and its angle is
clockwise from north.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["RoadView"]

GROUND = (0xDF, 0xE6, 0xD8)
MARKING = (0xF4, 0xF4, 0xF4)
ASPHALT = (0x5D, 0x63, 0x6E)
OUTLINE = (0x1D, 0x23, 0x30)
EGO = (0x20, 0xB2, 0x6B)
EGO_COLLIDED = (0xE5, 0x48, 0x4D)
LEADER = (0xF0, 0xB4, 0x29)
OTHER = (0x8F, 0x98, 0xA8)
PAD = 12.0
WHOLE_NETWORK_SCALE = 2.5  # px/m at and above which the network is drawn whole
FOLLOW_SCALE = 5.0  # px/m around the ego otherwise


class RoadView:
    """Draws frames of one scenario: ``RoadView(geometry)(observation) -> (H, W, 3) uint8``."""

    def __init__(self, geometry: Mapping[str, Any], width: int = 1200, height: int = 330) -> None:
        self.width, self.height = int(width), int(height)
        self.lanes = [
            (np.asarray(lane["shape"], dtype=np.float64), float(lane.get("width", 3.2)))
            for lane in geometry.get("lanes", [])
            if len(lane.get("shape", ())) >= 2
        ]
        if self.lanes:
            points = np.concatenate([shape for shape, _ in self.lanes])
            self.box = (*points.min(0), *points.max(0))
        else:
            self.box = (0.0, 0.0, 1.0, 1.0)
        self._headings: dict[str, float] = {}
        self._previous: dict[str, tuple[float, float]] = {}
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        self._px = xs + 0.5
        self._py = ys + 0.5

    def forget(self) -> None:
        """Drop what was seen of the other vehicles (their headings come from their moves)."""
        self._headings.clear()
        self._previous.clear()

    def _view(self, obs: Mapping[str, Any] | None) -> tuple[float, float, float]:
        x0, y0, x1, y1 = self.box
        fit = min(self.width / (x1 - x0 + 2 * PAD), self.height / (y1 - y0 + 2 * PAD))
        if fit >= WHOLE_NETWORK_SCALE or obs is None:
            return fit, (x0 + x1) / 2, (y0 + y1) / 2
        return FOLLOW_SCALE, float(obs["x"]), float(obs["y"])

    def __call__(self, obs: Mapping[str, Any] | None) -> np.ndarray:
        frame = np.empty((self.height, self.width, 3), dtype=np.uint8)
        frame[:] = GROUND
        scale, cx, cy = self._view(obs)

        def to_px(points: np.ndarray) -> np.ndarray:
            return np.stack(
                [
                    self.width / 2 + (points[:, 0] - cx) * scale,
                    self.height / 2 - (points[:, 1] - cy) * scale,
                ],
                axis=1,
            )

        for shape, width in self.lanes:  # markings show between the lanes
            self._polyline(frame, to_px(shape), max(1.0, width * scale + 2), MARKING)
        shrink = 1.5 if scale > 2 else 0.0
        for shape, width in self.lanes:
            self._polyline(frame, to_px(shape), max(1.0, width * scale - shrink), ASPHALT)
        if obs is None:
            return frame
        seen: dict[str, tuple[float, float]] = {}
        for other in obs.get("nearby") or []:
            vid, x, y = str(other["id"]), float(other["x"]), float(other["y"])
            before = self._previous.get(vid)
            if before is not None and math.hypot(x - before[0], y - before[1]) > 0.05:
                self._headings[vid] = math.degrees(math.atan2(x - before[0], y - before[1]))
            heading = self._headings.get(vid, float(obs.get("angle", 0.0)))
            seen[vid] = (x, y)
            color = LEADER if vid == obs.get("leader_id") else OTHER
            self._vehicle(frame, to_px(np.array([[x, y]]))[0], heading, scale, color)
        self._previous = seen
        self._headings = {k: v for k, v in self._headings.items() if k in seen}
        color = EGO_COLLIDED if obs.get("collision") else EGO
        ego = to_px(np.array([[float(obs["x"]), float(obs["y"])]]))[0]
        self._vehicle(frame, ego, float(obs.get("angle", 0.0)), scale, color)
        return frame

    def _window(self, lo: np.ndarray, hi: np.ndarray) -> tuple[slice, slice] | None:
        x0, y0 = max(0, int(lo[0])), max(0, int(lo[1]))
        x1, y1 = min(self.width, int(math.ceil(hi[0])) + 1), min(self.height, int(hi[1]) + 2)
        if x0 >= x1 or y0 >= y1:
            return None
        return slice(y0, y1), slice(x0, x1)

    def _polyline(
        self, frame: np.ndarray, pts: np.ndarray, width: float, color: Sequence[int]
    ) -> None:
        """A thick polyline with round joins: every pixel within width/2 of a segment."""
        half = width / 2
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            window = self._window(np.minimum(a, b) - half, np.maximum(a, b) + half)
            if window is None:
                continue
            px, py = self._px[window], self._py[window]
            d = b - a
            length2 = float(d @ d) or 1e-12
            t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / length2, 0.0, 1.0)
            inside = (px - a[0] - t * d[0]) ** 2 + (py - a[1] - t * d[1]) ** 2 <= half * half
            frame[window][inside] = color

    def _vehicle(
        self, frame: np.ndarray, front: np.ndarray, angle: float, scale: float, color: Sequence[int]
    ) -> None:
        """A car as the page draws it: its front bumper at ``front``, its body behind."""
        length, width = max(6.0, 4.5 * scale), max(4.0, 1.8 * scale)
        theta = math.radians(angle)
        ahead = np.array([math.sin(theta), -math.cos(theta)])  # clockwise from north, y down
        side = np.array([-ahead[1], ahead[0]])
        reach = length + width
        window = self._window(front - reach, front + reach)
        if window is None:
            return
        rx, ry = self._px[window] - front[0], self._py[window] - front[1]
        along = -(rx * ahead[0] + ry * ahead[1])  # 0 at the bumper, length at the rear
        across = rx * side[0] + ry * side[1]
        body = (along >= 0) & (along <= length) & (np.abs(across) <= width / 2)
        edge = body & ((along <= 1) | (along >= length - 1) | (np.abs(across) >= width / 2 - 1))
        frame[window][body] = color
        frame[window][edge] = OUTLINE
