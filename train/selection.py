"""Honest selection of a residual policy's settings: on validation seeds only.

    python -m train.selection runs/sweeps/residual_selection --tasks helix,random --episodes 32

For every trial (run folder) of a sweep (:mod:`train.sweep`), its validation-best model
(``best_policy.*``, chosen during training on the validation seeds) flies ``--episodes``
validation episodes (seeds ``VALIDATION_SEED_BASE + k``; never the test seeds) of each
``--tasks`` entry, in the run's training conditions (wind, randomization), and AGDI alone
(zero residual) flies the same episodes. The rule, fixed before looking at any number:

* feasible: no crash, and rotor chatter <= ``--chatter-ratio`` (2) x AGDI's on every task;
* chosen: the feasible setting with the lowest mean over tasks of the RMSE ratio policy /
  AGDI (IQM over its seeds when a setting has several); if none is feasible, the one with
  the lowest worst chatter ratio.

Writes ``selection.json`` and ``selection.md`` into the sweep folder and prints the table.
The test seeds are then touched once, by the final evaluation of the chosen setting's set
(``quad-gym bench``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from quad_gym import safe_io

from .config import VALIDATION_SEED_BASE, load_config

__all__ = ["evaluate_run", "select", "main"]


def evaluate_run(run: Path, tasks, episodes: int) -> dict:
    from .evaluate import run_episodes
    from .inference.policy import load_policy
    from .ship import rotor_chatter

    model = run / "best_policy.safetensors"
    pol = load_policy(model if model.exists() else run, torch_threads=1)
    cfg = pol.config
    seeds = range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + episodes)
    out = {}
    for task in tasks:
        kw = next((k for k in cfg.env_kwargs_list() if k["task"] == task), None) or pol.env_kwargs(task=task)
        res = run_episodes(pol.actor(), kw, seeds, skip=5.0)
        base = run_episodes(None, kw, seeds, skip=5.0)
        out[task] = {"rmse": float(np.nanmean(res["position_rmse"])), "agdi_rmse": float(np.nanmean(base["position_rmse"])),
                     "crashes": int(res["terminated"].sum()), "agdi_crashes": int(base["terminated"].sum()),
                     "chatter": rotor_chatter(pol.actor(), kw, seeds)["chatter"],
                     "agdi_chatter": rotor_chatter(None, kw, seeds)["chatter"]}
    return out


def select(rows: list[dict], fields: list[str], chatter_ratio: float = 2.0) -> dict:
    """Group rows by the swept fields and apply the rule of the module docstring."""
    from quad_gym.stats import iqm

    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(json.dumps(r["params"].get(f)) for f in fields), []).append(r)
    table = []
    for key, rs in groups.items():
        tasks = list(rs[0]["tasks"])
        ratio = iqm([[np.mean([r["tasks"][t]["rmse"] / r["tasks"][t]["agdi_rmse"] for t in tasks]) for r in rs]])
        chat = max(r["tasks"][t]["chatter"] / r["tasks"][t]["agdi_chatter"] for r in rs for t in tasks)
        crashes = sum(r["tasks"][t]["crashes"] for r in rs for t in tasks)
        table.append({"params": {f: json.loads(k) for f, k in zip(fields, key)}, "seeds": len(rs), "rmse_ratio": ratio,
                      "worst_chatter_ratio": chat, "crashes": crashes,
                      "feasible": bool(crashes == 0 and chat <= chatter_ratio),
                      "per_task": {t: {k: float(np.mean([r["tasks"][t][k] for r in rs])) for k in rs[0]["tasks"][t]}
                                   for t in tasks}})
    feas = [t for t in table if t["feasible"]]
    chosen = min(feas, key=lambda t: t["rmse_ratio"]) if feas else min(table, key=lambda t: t["worst_chatter_ratio"])
    return {"rule": f"feasible: 0 crashes and chatter <= {chatter_ratio} x AGDI on every task; chosen: lowest mean "
                    "RMSE ratio to AGDI (IQM over seeds)", "table": sorted(table, key=lambda t: t["rmse_ratio"]),
            "chosen": chosen["params"], "chosen_feasible": chosen["feasible"]}


def _md(sel: dict, fields) -> str:
    tasks = list(sel["table"][0]["per_task"]) if sel["table"] else []
    head = fields + [f"{t} RMSE (AGDI)" for t in tasks] + [f"{t} chatter (AGDI)" for t in tasks] + ["RMSE ratio", "feasible"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in sel["table"]:
        pt = t["per_task"]
        cells = [str(t["params"][f]) for f in fields]
        cells += [f"{pt[k]['rmse']:.4f} ({pt[k]['agdi_rmse']:.4f})" for k in tasks]
        cells += [f"{pt[k]['chatter']:.2f} ({pt[k]['agdi_chatter']:.2f})" for k in tasks]
        cells += [f"{t['rmse_ratio']:.3f}", "yes" if t["feasible"] else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Rule: {sel['rule']}. Chosen: {sel['chosen']}"
                 f"{'' if sel['chosen_feasible'] else ' (none feasible: least chatter)'}.")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.selection", description=__doc__.split("\n\n")[0])
    p.add_argument("sweep", help="a sweep folder (train.sweep): its run folders are evaluated")
    p.add_argument("--tasks", default="helix,random")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--chatter-ratio", type=float, default=2.0)
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    sweep = Path(args.sweep)
    meta = safe_io.read_json(sweep / "sweep.json", "sweep file")
    fields = sorted(meta["space"])
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    rows = []
    for run in sorted(d for d in sweep.iterdir() if (d / "config.json").exists() and (d / "run_info.json").exists()):
        cfg = load_config(run / "config.json")
        r = {"run": run.name, "params": {f: getattr(cfg, f) for f in fields}, "seed": cfg.seed,
             "tasks": evaluate_run(run, tasks, args.episodes)}
        print(json.dumps(r), flush=True)
        rows.append(r)
    sel = select(rows, fields, args.chatter_ratio)
    sel.update(runs=rows, episodes=args.episodes, seeds=[VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + args.episodes - 1])
    safe_io.write_json(sweep / "selection.json", sel, "selection file", indent=2)
    md = _md(sel, fields)
    safe_io.write_text(sweep / "selection.md", md + "\n", "selection table")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
