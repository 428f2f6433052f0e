"""The machine line every benchmark table starts with (shared by the benchmark scripts)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine() -> str:
    """Cores and CPU model, e.g. ``2 cores, Intel(R) Xeon(R) Processor (x86_64, Linux)``."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {model} ({platform.machine()}, {platform.system()})"
