"""What an exported entrant costs on a microcontroller: ``python -m quad_gym.train.export.cost``.

For each export (default: every registered controller and one run of every shipped policy,
exported afresh into a temporary folder) it measures, on this host:

* **ns per step**: ``c/cost_time.c`` steps the export (``cc -O2``) through a synthetic flight
  (``c/cost_inputs.h``), median of 9 repeats of the mean over 1000 steps;
* **FLOPs per step**: ``c/cost_count.cpp`` compiles the same source as C++ with ``float``
  replaced by a counting float (additions and subtractions, multiplications, divisions,
  square roots, comparisons, other math.h calls), averaged over that flight;
* **flash and RAM**: ``size`` of the ``cc -std=c99 -Os -c`` object (text + data is flash,
  data + bss static RAM), the state struct per vehicle, and the stack: the sum of every
  function's frame from ``-fstack-usage`` (a bound on the deepest call chain);
* **an STM32F405 estimate** (Cortex-M4F at 168 MHz), from the counts, not a measurement:
  1 cycle per add/mul/compare (VADD, VMUL, VCMP), 14 per divide and square root (VDIV,
  VSQRT), 100 per other math.h call (newlib's single-precision sinf/atan2f/tanhf are
  ~50-200), times 2 for loads, stores and branches.

Prints a table and writes the rows as JSON (``--out``). Needs a C compiler and, for the
FLOP counts, a C++ compiler (``c++``); without one those columns are empty.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .build import C_FLAGS, compiler, run_compiler
from .ccode import FRAGMENTS
from .exporter import export
from .outdir import read_manifest

__all__ = ["measure", "m4f_estimate_us", "DEFAULT_ENTRANTS", "main"]

#: (entrant, run) exported by default: every registered controller, one run of each shipped policy
DEFAULT_ENTRANTS = (("pid", None), ("se3", None), ("gdi", None), ("agdi", None), ("agdi_paper", None),
                    ("ppo_hover_fast", "seed0"), ("ppo_tracker", "seed250000000"), ("ppo_residual_agdi", "seed0"))
M4F_HZ = 168e6
CYCLES = {"add": 1, "mul": 1, "cmp": 1, "div": 14, "sqrt": 14, "math": 100}
OVERHEAD = 2.0


def m4f_estimate_us(flops: dict) -> float:
    """Estimated microseconds per step on a 168 MHz Cortex-M4F (see the module docstring)."""
    return OVERHEAD * sum(CYCLES[k] * flops[k] for k in CYCLES) / M4F_HZ * 1e6


def _run(args, what) -> str:
    res = subprocess.run(args, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{what} failed: {(res.stderr or res.stdout).strip().splitlines()[:1]}")
    return res.stdout


def measure(folder, prefix: str, work) -> dict:
    """The cost row of the export ``folder/PREFIX.c`` (build files in ``work``)."""
    folder, work = Path(folder), Path(work)
    work.mkdir(parents=True, exist_ok=True)
    src = folder / f"{prefix}.c"
    exe = work / f"{prefix}_time"
    run_compiler([*C_FLAGS, "-O2", f"-I{folder}", f"-I{FRAGMENTS}", f'-DQG_HEADER="{prefix}.h"',
                  str(FRAGMENTS / "cost_time.c"), str(src), "-o", str(exe), "-lm"], src.name)
    row = {"prefix": prefix, **json.loads(_run([str(exe)], "timing"))}
    row.pop("sink")
    obj = work / f"{prefix}.o"
    run_compiler([*C_FLAGS, "-Os", "-fstack-usage", "-c", str(src), "-o", str(obj)], src.name)
    text, data, bss = (int(x) for x in _run(["size", str(obj)], "size").splitlines()[1].split()[:3])
    su = obj.with_suffix(".su")
    frames = [int(m.group(1)) for m in re.finditer(r"\t(\d+)\t", su.read_text())] if su.exists() else []
    row.update(flash_bytes=text + data, static_ram_bytes=data + bss, stack_bound_bytes=sum(frames))
    cxx = shutil.which("c++")
    if cxx:
        cnt = work / f"{prefix}_count"
        _run([cxx, "-std=c++17", "-fpermissive", "-w", "-O1", f"-I{folder}", f"-I{FRAGMENTS}",
              f'-DQG_SOURCE="{src}"', str(FRAGMENTS / "cost_count.cpp"), "-o", str(cnt)], "c++ (FLOP count)")
        flops = json.loads(_run([str(cnt)], "FLOP count"))
        row["flops"] = flops
        row["flops_total"] = round(sum(v for k, v in flops.items() if k != "cmp"), 1)
        row["m4f_us_estimate"] = round(m4f_estimate_us(flops), 1)
    return row


def _table(rows) -> str:
    head = ["entrant", "ns/step here", "FLOPs/step", "flash B", "static RAM B", "state B", "stack B <=",
            "M4F 168 MHz us (est.)"]
    lines = [head]
    for r in rows:
        lines.append([r["entrant"], f"{r['ns_per_step']:.0f}", f"{r.get('flops_total', float('nan')):.0f}",
                      str(r["flash_bytes"]), str(r["static_ram_bytes"]), str(r["state_bytes"]),
                      str(r["stack_bound_bytes"]), f"{r.get('m4f_us_estimate', float('nan')):.0f}"])
    widths = [max(len(x[i]) for x in lines) for i in range(len(head))]
    out = ["  ".join(x.ljust(w) for x, w in zip(line, widths, strict=True)) for line in lines]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m quad_gym.train.export.cost", description=__doc__.splitlines()[0])
    p.add_argument("--exported", action="append", default=[], metavar="DIR",
                   help="measure these C exports (default: export the default entrants afresh)")
    p.add_argument("--out", default="results/export_cost.json", help="JSON file of the rows")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    if compiler() is None:
        print("export cost: error: no C compiler (cc or $CC)", file=sys.stderr)
        return 1
    rows = []
    with tempfile.TemporaryDirectory(prefix="quad_gym_cost_") as tmp:
        folders = [Path(d) for d in args.exported]
        if not folders:
            for i, (name, run) in enumerate(DEFAULT_ENTRANTS):
                folders.append(Path(tmp) / f"e{i}")
                export(name, "c", folders[-1], run=run)
        for folder in folders:
            manifest = read_manifest(folder)
            for r in manifest["runs"]:
                row = measure(folder / r["folder"], r["prefix"], Path(tmp) / "build")
                rows.append({"entrant": manifest["entrant"] + (f"/{r['run']}" if r["run"] else ""), "hash": r["hash"],
                             **row})
    print(_table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"host_compiler": compiler(), "rows": rows}, indent=1) + "\n")
    print(f"\nrows: {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
