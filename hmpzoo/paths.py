"""Where hmpzoo keeps what it downloads and converts."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """$HMPZOO_CACHE, else $XDG_CACHE_HOME/hmpzoo, else ~/.cache/hmpzoo (created on demand)."""
    root = os.environ.get("HMPZOO_CACHE") or Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hmpzoo"
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path
