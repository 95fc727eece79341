"""What machine a measurement ran on: every bench table and the demo report print this."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform's guess elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def describe(load: bool = True) -> str:
    """'<cpu>, N logical CPUs, Python X[, load average L at the start]'."""
    text = f"{cpu_model()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"
    return text + (f", load average {os.getloadavg()[0]:.1f} at the start" if load else "")
