"""The one error type of ``fluonerf-process``."""

from __future__ import annotations


class ProcessError(RuntimeError):
    """A capture cannot be turned into a data set; the message says why and what to do."""
