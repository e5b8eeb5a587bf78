"""Frames of a single env, drawn with Pillow's ``ImageDraw`` (the ``render`` extra).

``rgb_array`` frames are (480, 960, 3) uint8: left a top view (x-y), right a side view
(x-z), each centred on the reference, with the reference path (grey), the flown path
(blue), the vehicle's arms (rotor 1 red = front) and the wind arrow (green).
``human`` shows the same frame with matplotlib (the ``plot`` extra).

Memory and time are bounded: the drawn paths are the last ``history`` control steps
(600 = 6 s at 100 Hz) held in fixed ring buffers, so a frame costs the same at step 10
and at step 10^6 (about 1 ms), and the renderer's memory does not grow with the episode.
A recorder that keeps every frame of an episode (``RecordVideo`` holds them until the
episode ends, 1.4 MB each) needs ``video_length=`` or a ``step_trigger`` for long episodes.
"""

from __future__ import annotations

import numpy as np

from .dynamics import quat_to_rotmat
from .envs import layout as L

__all__ = ["Renderer"]

H, W = 480, 480
SPAN = 8.0  # metres shown across each panel
_BG = (250, 250, 250)
_COLORS = {
    "ref": (170, 170, 170),
    "path": (40, 90, 200),
    "arm": (30, 30, 30),
    "front": (220, 40, 40),
    "wind": (40, 160, 60),
    "grid": (225, 225, 225),
    "ground": (140, 100, 60),
    "divider": (120, 120, 120),
}
_ARM_SCALE = 4.0  # arms drawn 4x larger than life to be visible


def _pillow():
    try:
        from PIL import Image, ImageDraw
    except ImportError as e:  # pragma: no cover - Pillow is in the render/plot/test extras
        raise ImportError("QuadAGDI-v0 rendering needs Pillow: pip install 'quad_gym[render]'") from e
    return Image, ImageDraw


class Renderer:
    """Draws frames of env 0 of a ``QuadBatch``; ``record`` after every reset and step."""

    def __init__(self, history: int = 600):
        if int(history) < 2:
            raise ValueError(f"history must be an integer >= 2 (control steps of path drawn), got {history!r}")
        self._image, self._draw = _pillow()  # fail at construction, not at the first frame
        self.history = int(history)
        self._path = np.zeros((self.history, 3))
        self._ref_path = np.zeros((self.history, 3))
        self._count = 0  # points recorded since reset (the ring holds the last `history`)
        self._fig = None

    def __getstate__(self):
        # Pickling an env (e.g. into a worker) drops the display window and module refs.
        state = dict(self.__dict__)
        state.update(_fig=None, _image=None, _draw=None)
        state.pop("_im", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._image, self._draw = _pillow()

    def reset(self):
        self._count = 0

    def record(self, batch):
        info = batch.info[0]
        k = self._count % self.history
        self._path[k] = info[L.INFO_POS]
        self._ref_path[k] = info[L.INFO_REF_AT:L.INFO_REF_AT + 3]
        self._count += 1

    def paths(self) -> tuple[np.ndarray, np.ndarray]:
        """The drawn flown and reference paths, oldest first (at most ``history`` points)."""
        n = min(self._count, self.history)
        start = self._count - n
        idx = (np.arange(start, self._count)) % self.history
        return self._path[idx], self._ref_path[idx]

    def frame(self, batch) -> np.ndarray:
        img = self._image.new("RGB", (2 * W, H), _BG)
        draw = self._draw.Draw(img)
        info = batch.info[0]
        centre = info[L.INFO_REF_AT:L.INFO_REF_AT + 3].copy()
        pos = info[L.INFO_POS].copy()
        wind = info[L.INFO_WIND]
        rot = quat_to_rotmat(batch.state[0, L.STATE_QUAT])
        vehicle = batch.nominal_vehicle
        arm = vehicle.arm * _ARM_SCALE
        tips = [pos + rot @ np.array([x * arm, y * arm, 0.0]) for x, y in vehicle.rotor_xy]
        path, ref_path = self.paths()
        for panel, axes in ((0, (0, 1)), (1, (0, 2))):
            off = panel * W
            px = lambda pts, axes=axes, off=off: self._to_px(np.asarray(pts, float).reshape(-1, 3), centre, axes, off)  # noqa: E731
            self._grid(draw, off, centre, axes)
            if axes[1] == 2:
                draw.line(px([[centre[0] - SPAN, 0, 0], [centre[0] + SPAN, 0, 0]]), fill=_COLORS["ground"], width=2)
            if len(path) > 1:
                draw.line(px(ref_path), fill=_COLORS["ref"], width=1)
                draw.line(px(path), fill=_COLORS["path"], width=1)
            draw.line(px([pos, pos + 0.3 * wind]), fill=_COLORS["wind"], width=2)
            for i in reversed(range(len(tips))):  # rotor 1 (front) drawn last, on top
                draw.line(px([pos, tips[i]]), fill=_COLORS["front" if i == 0 else "arm"], width=3)
        draw.line([(W - 1, 0), (W - 1, H)], fill=_COLORS["divider"], width=2)
        return np.asarray(img, dtype=np.uint8).copy()

    # -- drawing primitives ------------------------------------------------------------
    @staticmethod
    def _to_px(points, centre, axes, off):
        u = (points[:, axes[0]] - centre[axes[0]]) / SPAN * (W / 2) + W / 2
        v = H / 2 - (points[:, axes[1]] - centre[axes[1]]) / SPAN * (H / 2)
        # Far-off points (a crash, a diverged state) are clamped well outside the panel so
        # Pillow clips the segment instead of drawing across the other panel.
        u = np.clip(u, -4 * W, 5 * W)
        v = np.clip(v, -4 * H, 5 * H)
        return np.column_stack((u + off, v)).ravel().tolist()  # flat [x0, y0, x1, ...]: fastest for Pillow

    @staticmethod
    def _grid(draw, off, centre, axes):
        for ax, is_u in ((axes[0], True), (axes[1], False)):
            start = np.floor(centre[ax] - SPAN)
            for g in np.arange(start, centre[ax] + SPAN + 1, 1.0):
                if is_u:
                    px = (g - centre[ax]) / SPAN * (W / 2) + W / 2
                    if 0 <= px < W:
                        draw.line([(off + int(px), 0), (off + int(px), H)], fill=_COLORS["grid"])
                else:
                    py = H / 2 - (g - centre[ax]) / SPAN * (H / 2)
                    if 0 <= py < H:
                        draw.line([(off, int(py)), (off + W - 1, int(py))], fill=_COLORS["grid"])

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
