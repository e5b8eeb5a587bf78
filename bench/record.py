"""``quad-gym record``: a video of one entrant flying one bench scenario (GIF or MP4).

    quad-gym record agdi --scenario helix_paper --out agdi.gif
    quad-gym record ppo_tracker.seed0 --scenario hard --out tracker_hard.mp4
    quad-gym record runs/my_run --scenario waypoints --out mine.gif --seconds 12

ENTRANT is what ``quad-gym bench`` flies: a registered controller (``agdi``, ``pid``, ...),
a shipped policy (``train/policies/<name>``; a shipped set's run as ``<set>.<run>``, the set
alone: its first run), or a path to a policy folder, a ``.safetensors`` policy or a policy
set (its first run). It flies the scenario's episode 0 (the bench's seed; ``--seed`` another)
in the single env's ``rgb_array`` mode (:mod:`quad_gym.render`: top and side view); a
controller flies as its zero residual, which is exactly its episode, a policy with its own
interface settings and observation extras, as in the bench (:mod:`bench.jobs`). Every
``--every``-th control step is a frame (default 5: 20 frames/s at 100 Hz, real speed).

``.gif`` needs Pillow (``pip install 'quad_gym[render]'``), ``.mp4`` imageio with its ffmpeg
(``pip install 'quad_gym[video]'``). Every argument (entrant, scenario, suffix, backend,
output folder) is checked before anything flies; nothing is written on an error.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from quad_gym.command_line import user_error
from quad_gym import render
from quad_gym.baselines.rollout import controller_names
from quad_gym.train.inference.actor import ExactActor, PaddedActor, extract_actor
from quad_gym.train.inference.augment import augmenter_spec, wrap_actor
from quad_gym.train.inference.interface import policy_interface
from quad_gym.train.inference.policy import load_policy
from quad_gym.train.inference.sets import is_set, load_set

from .plan import MODE_ONLY_KEYS, SHIPPED_DIR, discover_policies
from .scenarios import EVAL_SEED_BASE, SCENARIOS, get_scenario

__all__ = ["main", "build_parser", "resolve_entrant", "record", "VIDEO_SUFFIXES"]

#: Output suffix -> (modules it needs, the extra that installs them).
VIDEO_SUFFIXES = {".gif": (("PIL",), "render"), ".mp4": (("imageio", "imageio_ffmpeg"), "video")}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gym record", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("entrant", metavar="ENTRANT",
                   help="a registered controller, a shipped policy (a set's run: SET.RUN) or a policy folder, "
                        ".safetensors file or set folder")
    p.add_argument("--scenario", default="helix_paper",
                   help=f"bench scenario ({', '.join(SCENARIOS)}; SCENARIO@VEHICLE for another vehicle; "
                        "default helix_paper)")
    p.add_argument("--out", default=None, metavar="FILE.gif|FILE.mp4",
                   help="output video (default: <entrant>_<scenario>.gif in this folder)")
    p.add_argument("--seconds", type=float, default=6.0,
                   help="flight time recorded (default 6; the episode may end first)")
    p.add_argument("--seed", type=int, default=None,
                   help="episode seed (default: the bench's episode 0 of the scenario)")
    p.add_argument("--every", type=int, default=5,
                   help="one frame every K control steps (default 5: real speed at 100 Hz)")
    p.add_argument("--scale", type=float, default=0.5,
                   help="central fraction of each view kept, in (0, 1] (default 0.5: +-2 m around the vehicle)")
    p.add_argument("--trust-pickle", action="store_true", help="allow a legacy SB3 .zip policy (runs pickled code)")
    p.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    return p


def resolve_entrant(text: str, trust_pickle: bool = False):
    """``(label, env_kwargs, act)``: ``act(obs) -> action`` for one env, ``env_kwargs`` the entrant's
    interface settings (merged over the scenario's). Raises ValueError naming what is allowed."""

    if text in controller_names():
        zero = np.zeros(4, dtype=np.float32)
        return text, {"action_mode": "residual", "reference_controller": text}, (lambda obs: zero)
    shipped = {name: path for path, name in discover_policies()}
    path = Path(text)
    set_name, _, run = text.partition(".")
    if text in shipped:
        path = shipped[text]
    elif run and set_name in shipped and (shipped[set_name] / run).is_dir():
        path = shipped[set_name] / run
    elif not path.exists():
        raise ValueError(f"unknown entrant {text!r}: not a registered controller ({', '.join(controller_names())}), "
                         f"not a shipped policy in {SHIPPED_DIR} ({', '.join(shipped) or 'none'}, a set's run as "
                         "SET.RUN) and no such file or folder")
    return _policy(path, text, trust_pickle)


def _policy(path: Path, label: str, trust_pickle: bool):
    if is_set(path):
        path = load_set(path)[0][0]  # a set: its first run
    pol = load_policy(path, torch_threads=1, trust_pickle=trust_pickle)
    env_kw = policy_interface(pol.env_kwargs())
    for key, modes in MODE_ONLY_KEYS.items():  # as the bench: settings another action mode would not accept
        if env_kw.get("action_mode") not in modes:
            env_kw.pop(key, None)
    spec = extract_actor(pol)
    batch_act = ExactActor(spec) if spec is not None else PaddedActor(pol.act, pol.observation_size)
    act = wrap_actor(batch_act, augmenter_spec(pol.config))  # the policy's observation extras, from reset
    return label, env_kw, (lambda obs: np.asarray(act(np.asarray(obs)[None]))[0])


def _check_output(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"--out {out}: cannot write a {out.suffix or 'suffix-less'!r} file; allowed: "
                         f"{', '.join(VIDEO_SUFFIXES)}")
    modules, extra = VIDEO_SUFFIXES[suffix]
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise ModuleNotFoundError(f"writing {suffix} needs {', '.join(missing)}: pip install 'quad_gym[{extra}]'")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise ValueError(f"--out {out}: folder {folder} does not exist or is not writable")
    return suffix


def _frames(env_kwargs, act, seed, seconds, every, scale, label):
    from PIL import Image, ImageDraw  # pillow (the render extra): only when drawing frames


    env = gym.make("QuadAGDI-v0", render_mode="rgb_array", **env_kwargs)
    obs, info = env.reset(seed=seed)
    fps = env.metadata["render_fps"]
    w, h = render.W, render.H
    cw, ch = int(w * scale), int(h * scale)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    frames = []
    try:
        for k in range(max(1, int(round(seconds * fps)))):
            if k % every == 0:
                full = Image.fromarray(env.render())
                frame = Image.new("RGB", (2 * cw, ch))
                for panel in range(2):  # the centre of the top and the side view, side by side
                    frame.paste(full.crop((panel * w + x0, y0, panel * w + x0 + cw, y0 + ch)), (panel * cw, 0))
                draw = ImageDraw.Draw(frame)
                draw.line([(cw, 0), (cw, ch)], fill=render._COLORS["divider"], width=1)
                err = float(np.linalg.norm(info["position"] - info["reference"]["position"]))
                draw.text((6, 4), f"{label}   t = {k / fps:4.1f} s   |e| = {100 * err:4.1f} cm", fill=(0, 0, 0))
                frames.append(frame)
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                break
    finally:
        env.close()
    return frames, fps


def _save(frames, path: Path, suffix: str, frame_ms: int) -> None:
    if suffix == ".gif":
        from PIL import Image  # pillow (the render extra): only for a GIF


        colors = [render._BG, (0, 0, 0), *render._COLORS.values()]  # the renderer's own colours: no dithering
        pal = Image.new("P", (1, 1))
        flat = [c for rgb in colors for c in rgb]
        pal.putpalette(flat + flat[:3] * (256 - len(colors)))
        q = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
        q[0].save(path, save_all=True, append_images=q[1:], duration=frame_ms, loop=0, optimize=True)
    else:
        import imageio.v2 as imageio  # imageio (the video extra): only for an MP4

        with imageio.get_writer(path, fps=1000.0 / frame_ms, macro_block_size=1) as writer:
            for f in frames:
                writer.append_data(np.asarray(f))


def record(entrant: str, scenario: str, out, seconds: float = 6.0, seed=None, every: int = 5, scale: float = 0.5,
           trust_pickle: bool = False) -> dict:
    """Fly ``entrant`` on ``scenario`` and write the video ``out``; returns ``{"path", "frames", "bytes"}``."""
    out = Path(out)
    suffix = _check_output(out)
    sc = get_scenario(scenario)  # ValueError naming the known scenarios
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"--seconds must be > 0, got {seconds}")
    if int(every) != every or every < 1:
        raise ValueError(f"--every must be an integer >= 1, got {every}")
    if not 0 < scale <= 1:
        raise ValueError(f"--scale must be in (0, 1], got {scale}")
    label, interface, act = resolve_entrant(entrant, trust_pickle)
    env_kw = {**sc.env_kwargs(), **interface}
    seed = sc.seed(0, EVAL_SEED_BASE) if seed is None else int(seed)
    frames, fps = _frames(env_kw, act, seed, seconds, int(every), scale, label)
    _save(frames, out, suffix, frame_ms=round(1000 * every / fps))
    return {"path": out, "frames": len(frames), "bytes": out.stat().st_size, "seed": seed}


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    out = args.out or f"{Path(args.entrant).name}_{args.scenario.replace('@', '_')}.gif"
    try:
        res = record(args.entrant, args.scenario, out, args.seconds, args.seed, args.every, args.scale,
                     args.trust_pickle)
    except (ModuleNotFoundError, ValueError, FileNotFoundError) as e:  # a missing video backend names its extra
        return user_error(f"quad-gym record: error: {e}", args.debug, code=2)
    print(f"{res['path']}: {res['frames']} frames, {res['bytes'] / 1e6:.2f} MB ({args.entrant} on {args.scenario}, "
          f"seed {res['seed']})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
