"""Crash logs: the full traceback of an unexpected exception, written where the user will find it.

A bake writes ``CACHE/logs/crash-<UTC time>-<pid>.log`` (atomically: a temporary name, then rename);
commands without a cache (or a cache that cannot be written) use the system's temporary folder. The
terminal gets one line naming the file (:class:`pipeline.errors.InternalError`); ``-v`` also prints
the traceback there.
"""
from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
import traceback


def crash_text(exc: BaseException, context: str) -> str:
    """The log text: what ran (command line, versions), where, and the chained traceback."""
    import numpy

    head = [f"marangoni crash log, {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC",
            f"context: {context}",
            f"command: {' '.join(sys.argv)}",
            f"python {platform.python_version()}, numpy {numpy.__version__}, {platform.platform()}",
            ""]
    return "\n".join(head) + "".join(traceback.format_exception(exc))


def write_crash_log(folder: str | None, exc: BaseException, context: str) -> str:
    """Write the crash log of ``exc`` under ``folder/logs`` (or the temporary folder); returns its path."""
    from .cache import atomic_write_bytes

    name = f"crash-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}.log"
    data = crash_text(exc, context).encode()
    for base in ([os.path.join(folder, "logs")] if folder else []) + [tempfile.gettempdir()]:
        try:
            os.makedirs(base, exist_ok=True)
            path = os.path.join(base, name)
            atomic_write_bytes(path, data)
            return path
        except OSError:
            continue
    return "(no writable folder for the crash log)"
