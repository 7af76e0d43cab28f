"""Telemetry log writer: each record is an 8-byte big-endian µs wall timestamp followed by the raw packet
(the .tlog format pymavlink's mavlogdump reads; ARCHITECTURE.md, run folder). Records are in time order: a packet
stamped at receipt by one thread and written after a later one from another gets the later stamp (µs apart).

A write that fails (disk full, file too large, I/O error) never reaches the caller (a receiver thread): the writer
stops, keeps what it wrote, records why in `failed` and calls on_failure(reason) once - the flight goes on without
its tlog (ARCHITECTURE.md, run folder)."""

import os
import struct
import threading
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str, on_failure=None):
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise ValueError(f"tlog_path {path!r}: folder {folder!r} does not exist; create it or pass tlog_path=None")
        self._file = open(path, "ab")
        self._lock = threading.Lock()
        self.path = path
        self.packets_written = 0
        self._last_us = 0
        self.failed = ""                    # why writing stopped ('' while it works)
        self._on_failure = on_failure

    def _fail(self, exc: OSError) -> None:
        """With the lock held: stop writing for good, once."""
        if self.failed:
            return
        self.failed = f"{type(exc).__name__}: {exc.strerror or exc}"
        try:
            self._file.close()
        except OSError:
            pass
        if self._on_failure is not None:
            try:
                self._on_failure(self.failed)
            except Exception:       # the caller's sink must never stop the receiver
                pass

    def write(self, packet: bytes, wall_s: float | None = None, flush: bool = True) -> None:
        """flush=False: the caller flushes (once per batch of received packets, before it handles them)."""
        stamp_us = int((time.time() if wall_s is None else wall_s) * 1e6)
        with self._lock:
            if self._file.closed:
                return
            stamp_us = self._last_us = max(stamp_us, self._last_us)
            try:
                self._file.write(_STAMP.pack(stamp_us) + bytes(packet))
                if flush:
                    self._file.flush()
            except OSError as exc:
                self._fail(exc)
                return
            self.packets_written += 1

    def flush(self) -> None:
        with self._lock:
            if not self._file.closed:
                try:
                    self._file.flush()
                except OSError as exc:
                    self._fail(exc)

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                try:
                    self._file.close()
                except OSError as exc:
                    self._fail(exc)
