"""Running the ``gonio`` command as a user does: a real subprocess, its output and exit code."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

#: The project folder (where ``configs/`` lives).
REPO = Path(__file__).resolve().parents[2]


def gonio(
    *args: str | Path,
    cwd: Path | None = None,
    env: Mapping[str, str] | None = None,
    timeout: float = 300,
) -> subprocess.CompletedProcess[str]:
    """``python -m gonio.cli ARGS``; never raises on a non-zero exit (tests check it)."""
    return subprocess.run(
        [sys.executable, "-m", "gonio.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=cwd,
        env=None if env is None else dict(env),
    )
