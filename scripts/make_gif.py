"""Regenerate the README's flight GIFs: AGDI and the shipped residual policy on the helix.

    python scripts/make_gif.py            # writes docs/img/flight_agdi.gif, flight_ppo_residual_agdi.gif

Each GIF is the env's own ``rgb_array`` frames (top and side view, ``quad_gym.render``) of
the paper's scenario B (helix, ``paper`` wind and -10 % parameters), every ``--every``-th
control step so that it plays at real speed (100 Hz / 5 = 20 frames/s), the central
+-4 m of each view (the vehicle is at the centre), in the renderer's own colours (a fixed
palette, no dithering), so that each file stays under 1 MB. AGDI flies as the
residual env with a zero action (exactly the AGDI episode); the policy (run ``seed0`` of the
shipped set, ``train/policies/ppo_residual_agdi``) adds its residual.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import quad_gym  # noqa: E402,F401
from quad_gym import render  # noqa: E402
from quad_gym.train.inference.policy import load_policy  # noqa: E402
from quad_gym.train.inference.sets import is_set, load_set  # noqa: E402

POLICY = ROOT / "train" / "policies" / "ppo_residual_agdi"
SCENARIO = dict(task="helix", wind="paper", randomize="paper")


def fly(act, env_kwargs, seconds, every, scale, label):
    env = gym.make("QuadAGDI-v0", render_mode="rgb_array", **{**env_kwargs, **SCENARIO})
    obs, info = env.reset(seed=0)
    fps = env.metadata["render_fps"]
    frames = []
    for k in range(int(seconds * fps)):
        if k % every == 0:
            frame = Image.fromarray(env.render())
            err = np.linalg.norm(info["position"] - info["reference"]["position"])
            frame = crop(frame, scale)
            ImageDraw.Draw(frame).text((6, 4), f"{label}   t = {k / fps:4.1f} s   |e| = {100 * err:4.1f} cm",
                                       fill=(0, 0, 0))
            frames.append(frame)
        obs, _, term, trunc, info = env.step(act(obs))
        if term or trunc:
            break
    env.close()
    return frames, fps


def crop(frame, keep):
    """The central ``keep`` fraction of each panel (top and side view), side by side."""
    w, h = render.W, render.H
    cw, ch = int(w * keep), int(h * keep)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    out = Image.new("RGB", (2 * cw, ch))
    for p in range(2):
        out.paste(frame.crop((p * w + x0, y0, p * w + x0 + cw, y0 + ch)), (p * cw, 0))
    ImageDraw.Draw(out).line([(cw, 0), (cw, ch)], fill=render._COLORS["divider"], width=1)
    return out


def _palette():
    colors = [render._BG, (0, 0, 0), *render._COLORS.values()]
    pal = Image.new("P", (1, 1))
    flat = [c for rgb in colors for c in rgb]
    pal.putpalette(flat + flat[:3] * (256 - len(colors)))
    return pal


def save_gif(frames, path, frame_ms):
    palette = _palette()
    quantized = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    quantized[0].save(path, save_all=True, append_images=quantized[1:], duration=frame_ms, loop=0, optimize=True)
    return path.stat().st_size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="flight time shown (default: 6)")
    ap.add_argument("--every", type=int, default=5, help="keep every k-th control step (default: 5 -> 20 fps)")
    ap.add_argument("--scale", type=float, default=0.5,
                    help="central fraction of each view kept (default: 0.5 -> +-4 m, 480x240 pixels)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img", help="output folder (default: docs/img)")
    args = ap.parse_args(argv)
    policy = load_policy(load_set(POLICY)[0][0] if is_set(POLICY) else POLICY)  # a set: its first run
    actor = policy.actor()  # the policy's own observation (one episode, flown from its reset)
    kwargs = policy.env_kwargs()
    kwargs = {k: v for k, v in kwargs.items() if k not in SCENARIO}
    args.out.mkdir(parents=True, exist_ok=True)
    for name, act, label in (
        ("agdi", lambda obs: np.zeros(4, np.float32), "AGDI"),
        ("ppo_residual_agdi", lambda obs: actor(obs[None])[0], "PPO residual on AGDI"),
    ):
        frames, fps = fly(act, kwargs, args.seconds, args.every, args.scale, label)
        path = args.out / f"flight_{name}.gif"
        size = save_gif(frames, path, frame_ms=round(1000 * args.every / fps))
        print(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {len(frames)} frames, "
              f"{size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
