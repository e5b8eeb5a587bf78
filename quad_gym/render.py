"""Frames of a single env: a pure-numpy rasteriser (no display, no extra dependency).

``rgb_array`` frames are (480, 960, 3) uint8: left a top view (x-y), right a side view
(x-z), each centred on the reference, with the reference path (grey), the flown path
(blue), the vehicle's four arms (rotor 1 red = front) and the wind arrow (green).
``human`` shows the same frame with matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

import numpy as np

from .dynamics import quat_to_rotmat

__all__ = ["Renderer"]

H, W = 480, 480
SPAN = 8.0  # metres shown across each panel
_BG = np.array([250, 250, 250], np.uint8)
_COLORS = {
    "ref": (170, 170, 170),
    "path": (40, 90, 200),
    "arm": (30, 30, 30),
    "front": (220, 40, 40),
    "wind": (40, 160, 60),
    "grid": (225, 225, 225),
    "ground": (140, 100, 60),
}


class Renderer:
    def __init__(self, history: int = 600):
        self.history = history
        self.path: list = []
        self.ref_path: list = []
        self._fig = None

    def reset(self):
        self.path.clear()
        self.ref_path.clear()

    def record(self, batch):
        info = batch.info[0]
        self.path.append(info[0:3].copy())
        self.ref_path.append(info[16:19].copy())
        if len(self.path) > self.history:
            del self.path[0], self.ref_path[0]

    def frame(self, batch) -> np.ndarray:
        img = np.empty((H, 2 * W, 3), np.uint8)
        img[:] = _BG
        info = batch.info[0]
        centre = info[16:19]
        rot = quat_to_rotmat(batch.state[0, 6:10])
        arm = batch.params[0, 1] * 4.0  # drawn 4x larger than life to be visible
        for panel, axes in ((0, (0, 1)), (1, (0, 2))):
            off = panel * W
            self._grid(img, off, centre, axes)
            if axes[1] == 2:
                self._polyline(img, off, centre, axes, np.array([[centre[0] - SPAN, 0, 0], [centre[0] + SPAN, 0, 0]]),
                               _COLORS["ground"])
            if len(self.ref_path) > 1:
                self._polyline(img, off, centre, axes, np.array(self.ref_path), _COLORS["ref"])
                self._polyline(img, off, centre, axes, np.array(self.path), _COLORS["path"])
            pos = info[0:3]
            wind = info[28:31]
            self._polyline(img, off, centre, axes, np.array([pos, pos + 0.3 * wind]), _COLORS["wind"], 2)
            for i, body in reversed(list(enumerate(([1, 0, 0], [0, -1, 0], [-1, 0, 0], [0, 1, 0])))):
                tip = pos + rot @ (np.array(body, float) * arm)
                self._polyline(img, off, centre, axes, np.array([pos, tip]), _COLORS["front" if i == 0 else "arm"], 3)
        img[:, W - 1 : W + 1] = 120
        return img

    # -- drawing primitives ------------------------------------------------------------
    @staticmethod
    def _to_px(points, centre, axes):
        u = (points[:, axes[0]] - centre[axes[0]]) / SPAN * (W / 2) + W / 2
        v = H / 2 - (points[:, axes[1]] - centre[axes[1]]) / SPAN * (H / 2)
        return u, v

    def _polyline(self, img, off, centre, axes, points, color, width=1):
        u, v = self._to_px(points, centre, axes)
        for k in range(len(points) - 1):
            n = int(max(abs(u[k + 1] - u[k]), abs(v[k + 1] - v[k]), 1)) + 1
            if n > 4 * W:
                continue
            uu = np.linspace(u[k], u[k + 1], n).astype(int)
            vv = np.linspace(v[k], v[k + 1], n).astype(int)
            for d in range(-(width // 2), width // 2 + 1):
                for a, b in ((uu + d, vv), (uu, vv + d)):
                    ok = (a >= 0) & (a < W) & (b >= 0) & (b < H)
                    img[b[ok], off + a[ok]] = color

    def _grid(self, img, off, centre, axes):
        for ax, is_u in ((axes[0], True), (axes[1], False)):
            start = np.floor(centre[ax] - SPAN)
            for g in np.arange(start, centre[ax] + SPAN + 1, 1.0):
                px = (g - centre[ax]) / SPAN * (W / 2) + W / 2
                if is_u and 0 <= px < W:
                    img[:, off + int(px)] = _COLORS["grid"]
                elif not is_u:
                    py = H / 2 - (g - centre[ax]) / SPAN * (H / 2)
                    if 0 <= py < H:
                        img[int(py), off : off + W] = _COLORS["grid"]

    def show(self, frame):
        try:
            import matplotlib.pyplot as plt
        except ImportError as e:  # pragma: no cover
            raise ImportError("render_mode='human' needs matplotlib: pip install 'quad_gym[plot]'") from e
        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots(figsize=(9.6, 4.8))
            ax.axis("off")
            self._im = ax.imshow(frame)
        else:
            self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self):
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
