"""Take an entrant out of the simulator: C99 for a microcontroller, ONNX for a learned policy.

:func:`export` writes one entrant into a folder: ``--format c`` a self-contained ``PREFIX.c`` /
``PREFIX.h`` pair per run (float32, no heap, only ``<math.h>``; the header states the contract),
``--format onnx`` the actor of a learned policy with its observation normalisation folded in.
Entrants: the registered controllers with an exporter (:data:`controllers.EXPORTERS`) and the
learned policies (a run folder, a set of runs, or a shipped name from ``train/policies/``).
:mod:`.build` compiles a C export on the host and flies it in the simulator
(:class:`build.ExportedController`); ``quad-gym export`` is :mod:`.cli`.
"""

from __future__ import annotations

from .errors import ExportError, NotExportableError, UnknownFormatError
from .exporter import FORMATS, export, resolve_entrant

__all__ = ["export", "resolve_entrant", "FORMATS", "ExportError", "NotExportableError", "UnknownFormatError"]
