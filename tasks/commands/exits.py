"""The exit codes of train.py / evaluate.py (README "Reliability / exit codes"):

  0 done; 1 an unexpected failure (a bug: one line, the traceback in a log or with --debug);
  2 a bad flag, file or folder, or a folder another run is writing (``UserError``);
  3 a resource ran out at run time (disk, host or accelerator memory: :func:`resource_fault`);
  130 stopped by Ctrl-C (SIGINT), 143 stopped by SIGTERM: what was kept is said in one line.
"""

from __future__ import annotations

import errno

EXIT_BUG, EXIT_USER, EXIT_RESOURCE = 1, 2, 3


def exit_code_of_signal(signum: int) -> int:
    """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(signum)


def resource_fault(exc: BaseException) -> str | None:
    """What ran out, if ``exc`` is a resource fault: 'disk space (writing PATH)', 'host
    memory' or 'accelerator memory (XLA ...)'; None for any other exception."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        where = f" writing {exc.filename}" if exc.filename else ""
        return f"disk space ({errno.errorcode[exc.errno]}{where})"
    if isinstance(exc, MemoryError):
        return "host memory (MemoryError" + (f": {exc}" if str(exc) else "") + ")"
    text = str(exc)
    if type(exc).__name__ in ("XlaRuntimeError", "JaxRuntimeError") and (
            "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text):
        first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
        return f"accelerator/XLA memory ({first[:160]})"
    return None
