"""Where a result came from: the code version, the packages and the machine.

Every run summary carries :func:`collect`'s mapping, so a leaderboard row can be traced to
the commit, library versions and CPU that produced it (its config and seeds sit beside it).

>>> sorted(collect())[:3]
['cpu', 'cpu_count', 'git_commit']
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PACKAGES", "collect", "machine_description"]

#: Distributions whose versions decide the numbers (import name differs for sb3).
PACKAGES = ("flightbench", "jsbsim", "gymnasium", "stable-baselines3", "torch", "numpy",
            "numba", "scipy", "pydantic")

_REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=_REPO, capture_output=True, text=True,
                             timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine_description() -> str:
    """CPU and Python, for the header of a benchmark report."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}; Python {platform.python_version()}; numpy {_version('numpy')}"


def collect() -> dict[str, Any]:
    """Git commit (and whether the tree had local changes), versions, CPU, Python, time."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "packages": {name: _version(name) for name in PACKAGES},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": machine_description().split(";")[0],
        "cpu_count": os.cpu_count(),
        "time_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
