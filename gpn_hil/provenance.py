"""What produced a file: the code version recorded next to every shipped dataset and model."""

from __future__ import annotations

import subprocess
from pathlib import Path

import gpn_hil


def code_version() -> str:
    """Package version, plus the git commit when run from a checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(gpn_hil.__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{gpn_hil.__version__}+{commit}" if commit else gpn_hil.__version__
