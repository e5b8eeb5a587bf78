"""The TrainConfig reference table of ``train/README.md``, generated from the dataclass's fields.

    python -m quad_gym.train.config_reference            # rewrite the table in train/README.md
    python -m quad_gym.train.config_reference --check    # exit 1 if it is out of date

The table sits between ``<!-- config-reference:begin -->`` and ``<!-- config-reference:end -->``; one table
per section (``train.config.SECTIONS``), each field with its flag, default, unit and meaning, as
``quad-gym train --help`` lists them (:mod:`train.cli`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .cli import _default_text, flags_of
from .config import SECTIONS, TrainConfig

__all__ = ["BEGIN", "END", "README", "reference_table", "updated"]

BEGIN, END = "<!-- config-reference:begin -->", "<!-- config-reference:end -->"
README = Path(__file__).resolve().parent / "README.md"


def reference_table() -> str:
    """The markdown tables, section by section, in field order."""
    fields = dataclasses.fields(TrainConfig)
    lines = ["Generated from `TrainConfig` (`python -m quad_gym.train.config_reference`); `config.json` keeps "
             "these flat names. Each field is also `quad-gym train --FIELD-NAME` (`--set FIELD=VALUE` for any).", ""]
    for section, title in SECTIONS.items():
        lines += [f"**{section}**: {title}", "", "| field | flag | default | unit | meaning |", "|---|---|---|---|---|"]
        for f in fields:
            if f.metadata["section"] == section:
                meaning = f.metadata["help"].replace("|", "\\|")
                lines.append(f"| `{f.name}` | `{flags_of(f)[0]}` | `{_default_text(f)}` | {f.metadata['unit']} | "
                             f"{meaning} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def updated(text: str) -> str:
    """``text`` with the table between the markers replaced; a missing marker raises ``ValueError`` naming it."""
    for marker in (BEGIN, END):
        if text.count(marker) != 1:
            raise ValueError(f"train/README.md: needs exactly one {marker} line, found {text.count(marker)}")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{reference_table()}{END}{tail}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m quad_gym.train.config_reference", description=__doc__.split("\n\n")[0])
    p.add_argument("--readme", default=str(README), help="the file holding the markers (default train/README.md)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the table is out of date")
    args = p.parse_args(argv)
    path = Path(args.readme)
    try:
        text = path.read_text()
        new = updated(text)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f"{path}: the config reference is out of date; run python -m quad_gym.train.config_reference",
                  file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    print(f"wrote the config reference into {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
