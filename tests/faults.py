"""Fault injection for tests: run Python code in a child process that is killed (SIGKILL) in the middle of a
chosen file write, as a power cut or ``kill -9`` would stop it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

#: Installed in the child before its code: the ``nth`` file opened for writing whose path matches ``pattern``
#: (fnmatch on the full path) gets half of its first write, then the process is killed.
_PREAMBLE = """
import builtins, fnmatch, io, os, signal
_pattern, _nth, _seen, _open = {pattern!r}, {nth}, [0], io.open

class _KilledMidWrite(io.BufferedWriter):
    def write(self, data):
        data = bytes(data)
        super().write(data[: max(1, len(data) // 2)])
        self.flush()
        os.kill(os.getpid(), signal.SIGKILL)

def _open_and_maybe_kill(file, mode="r", *args, **kwargs):
    if any(c in mode for c in "wax") and isinstance(file, (str, os.PathLike)) and fnmatch.fnmatch(os.fspath(file), _pattern):
        _seen[0] += 1
        if _seen[0] == _nth:
            writer = _KilledMidWrite(io.FileIO(file, mode.replace("b", "").replace("t", "")))
            return writer if "b" in mode else io.TextIOWrapper(writer, encoding=kwargs.get("encoding") or "utf-8")
    return _open(file, mode, *args, **kwargs)

io.open = builtins.open = _open_and_maybe_kill
"""


def run_python(
    code: str, cwd: Path, kill_at: str | None = None, nth: int = 1, timeout: float = 300
) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (this package importable, one thread).

    :param kill_at: fnmatch pattern of a path; the ``nth`` write of a matching file is cut in half and the child
        killed with SIGKILL (return code -9). ``None`` runs the code undisturbed.
    """
    source = textwrap.dedent(code)
    if kill_at is not None:
        source = _PREAMBLE.format(pattern=kill_at, nth=nth) + source
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run(
        [sys.executable, "-c", source], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
