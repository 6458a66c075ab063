"""Keep the CLI's streams clean: results on stdout, logs on stderr, native chatter tamed.

Why at the file-descriptor level: pybullet (and any other C library) prints with C stdio
straight to fd 1 and fd 2, past ``sys.stdout``/``sys.stderr`` ("pybullet build time: ..."
when imported, more with the GUI). Swapping Python's stream objects cannot catch that. So
:class:`NativeOutput` points fd 1 and fd 2 at a pipe for the duration of the command, gives
Python fresh stream objects on copies of the *original* descriptors (so the verdict still
reaches stdout and our logs stderr, unchanged), and a reader thread turns every line that
arrives on the pipe into something that fits the mode:

* ``json``: a JSON log line on stderr (``{"event": "native_output", "text": ...}``), so
  that with ``--log-json`` every stderr line parses as JSON; a line that already is JSON
  passes as it is.
* ``quiet``: the pybullet banner is dropped; anything else passes to stderr unchanged.

Python ``warnings`` are routed through structlog in ``json`` mode for the same reason.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import warnings
from datetime import UTC, datetime
from types import TracebackType
from typing import IO, Any

BANNER_PREFIX = "pybullet build time"


def json_line(event: str, level: str = "info", **fields: Any) -> str:
    """One JSON log line shaped like structlog's (event, level, timestamp)."""
    record = {"event": event, "level": level, **fields,
              "timestamp": datetime.now(UTC).isoformat().replace("+00:00", "Z")}
    return json.dumps(record, default=str)


class NativeOutput:
    """Context manager capturing fd 1 and fd 2 (see the module docstring); mode json|quiet."""

    def __init__(self, mode: str):
        if mode not in ("json", "quiet"):
            raise ValueError(f"mode must be 'json' or 'quiet', got {mode!r}")
        self.mode = mode
        self._saved: tuple[int, int] | None = None
        self._streams: tuple[IO[str], IO[str]] | None = None
        self._thread: threading.Thread | None = None
        self._showwarning: Any = None

    def __enter__(self) -> NativeOutput:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = (os.dup(1), os.dup(2))
        read_end, write_end = os.pipe()
        os.dup2(write_end, 1)
        os.dup2(write_end, 2)
        os.close(write_end)
        self._saved = saved
        self._streams = (sys.stdout, sys.stderr)
        sys.stdout = os.fdopen(os.dup(saved[0]), "w", buffering=1, encoding="utf-8")
        sys.stderr = os.fdopen(os.dup(saved[1]), "w", buffering=1, encoding="utf-8",
                               errors="backslashreplace")
        self._thread = threading.Thread(target=self._pump, args=(read_end,), daemon=True,
                                        name="native-output")
        self._thread.start()
        if self.mode == "json":
            self._showwarning = warnings.showwarning
            warnings.showwarning = self._warning
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        assert self._saved is not None and self._streams is not None
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os.dup2(self._saved[0], 1)  # closes the pipe's write ends: the reader sees EOF
            os.dup2(self._saved[1], 2)
            if self._thread is not None:
                self._thread.join(timeout=5.0)
            ours = (sys.stdout, sys.stderr)
            sys.stdout, sys.stderr = self._streams
            for stream in ours:
                stream.close()
            for fd in self._saved:
                os.close(fd)
            if self._showwarning is not None:
                warnings.showwarning = self._showwarning

    def _pump(self, read_end: int) -> None:
        with os.fdopen(read_end, "rb") as pipe:
            for raw in pipe:
                line = raw.decode("utf-8", "backslashreplace").rstrip("\r\n")
                out = self._translate(line)
                if out is not None:
                    assert self._saved is not None
                    os.write(self._saved[1], (out + "\n").encode())

    def _translate(self, line: str) -> str | None:
        if not line.strip():
            return None
        if self.mode == "quiet":
            return None if line.startswith(BANNER_PREFIX) else line
        try:
            json.loads(line)
            if line.lstrip().startswith("{"):
                return line
        except ValueError:
            pass
        source = "pybullet" if "pybullet" in line or line.startswith("b3") else "native"
        level = "warning" if "warn" in line.lower() or "error" in line.lower() else "info"
        return json_line("native_output", level, source=source, text=line)

    def _warning(self, message: Warning | str, category: type[Warning], filename: str,
                 lineno: int, file: Any = None, line: str | None = None) -> None:
        print(json_line("python_warning", "warning", category=category.__name__,
                        message=str(message), file=filename, line=lineno), file=sys.stderr)
