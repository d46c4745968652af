"""The wall time of the running command, from the process's own start (base layer, no imports
of palpate): what ``time palpate ...`` reports as ``real``, imports and file writing included."""

from __future__ import annotations

import os
import time

_IMPORTED = time.time()
"""When this module was first imported (the fallback start where /proc is not there)."""


def process_start_time() -> float:
    """The process's start as a Unix time [s]: from Linux's /proc (the kernel's record of the
    start, in clock ticks since boot); elsewhere the first import of this module."""
    try:
        with open("/proc/self/stat", "rb") as f:
            # Field 22 (starttime) counts from the end of the command name "(...)".
            fields = f.read().rsplit(b")", 1)[1].split()
        start_ticks = int(fields[19])
        with open("/proc/uptime", "rb") as f:
            uptime = float(f.read().split()[0])
        return time.time() - uptime + start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return _IMPORTED


def process_wall_time_s() -> float:
    """Seconds of wall time since the process started (:func:`process_start_time`)."""
    return max(time.time() - process_start_time(), 0.0)
