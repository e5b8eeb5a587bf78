"""The named one-line errors of an export (each raised before anything is written)."""

from __future__ import annotations

__all__ = ["ExportError", "NotExportableError", "UnknownFormatError"]


class ExportError(ValueError):
    """An export that cannot be made as asked."""


class NotExportableError(ExportError):
    """The entrant has no export hook for this format (e.g. a third-party controller)."""


class UnknownFormatError(ExportError):
    """A --format that is not one of FORMATS."""
