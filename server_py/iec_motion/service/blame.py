"""Whose fault an exception is: a refusal of ours (the client's mistake) or a bug.

Shared by errors.py (the status of an exception in this process) and engine_host.py
(which decides in the host process, where the traceback still exists, what may cross
back to the server as a client error).
"""

from __future__ import annotations

import linecache

_LIBRARIES = ("numpy", "scipy", "pywt", "pandas", "google", "grpc")


def from_a_library(exc: BaseException) -> bool:
    """A ValueError numpy (or another library) raised is a bug of ours, not the client's
    mistake ("cannot reshape array of size 0"). Ours are explicit `raise` statements in
    iec_motion's code; a library's come from its files, or from a C function called on a
    line that raises nothing itself."""
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb
        tb = tb.tb_next
    if last is None:
        return False
    filename = last.tb_frame.f_code.co_filename
    parts = filename.replace("\\", "/").split("/")
    if any(name in parts for name in _LIBRARIES):
        return True
    return "raise" not in linecache.getline(filename, last.tb_lineno)
