"""Where ltrace finds the shared research data (read in place, never copied)."""

from __future__ import annotations

import os
from pathlib import Path


def data_root() -> Path:
    """``$LTRACE_DATA``, default ``../shared/data`` beside the repository."""
    return Path(os.environ.get("LTRACE_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))
