"""Telemetry log writer: each record is an 8-byte big-endian µs wall timestamp followed by the raw packet
(the .tlog format pymavlink's mavlogdump reads; ARCHITECTURE.md, run folder). Records are in time order: a packet
stamped at receipt by one thread and written after a later one from another gets the later stamp (µs apart).

A write or flush that fails (disk full, file too large, I/O error) never reaches the caller - a receiver thread or
a command send: the log stops there, cut back to the last whole record it flushed (pymavlink reads it to the end),
`failed` holds the reason and on_failure (once) is told."""

import os
import struct
import threading
import time
from typing import Callable

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Records are collected in memory and written by flush in one system call each (the file is unbuffered): a
    SIGKILL at any moment leaves whole records only, and pymavlink reads the file to its end."""

    def __init__(self, path: str, on_failure: Callable[[str], None] | None = None):
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise ValueError(f"tlog_path {path!r}: folder {folder!r} does not exist; create it or pass tlog_path=None")
        self._file = open(path, "ab", buffering=0)
        self._pending = bytearray()
        self._lock = threading.Lock()
        self.path = path
        self.packets_written = 0
        self.failed: str | None = None
        self._on_failure = on_failure
        self._last_us = 0
        self._flushed_bytes = self._file.seek(0, os.SEEK_END)   # the file's size after the last whole flush

    def write(self, packet: bytes, wall_s: float | None = None, flush: bool = True) -> None:
        """flush=False: the caller flushes (once per batch of received packets, before it handles them)."""
        stamp_us = int((time.time() if wall_s is None else wall_s) * 1e6)
        with self._lock:
            if self._file.closed:
                return
            stamp_us = self._last_us = max(stamp_us, self._last_us)
            self._pending += _STAMP.pack(stamp_us) + bytes(packet)
            self.packets_written += 1
            if flush:
                self._flush_locked()

    def flush(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        data, done = bytes(self._pending), 0
        try:
            while done < len(data):        # a regular file takes it whole, except at a size limit (short write)
                done += self._file.write(data[done:])
        except OSError as exc:
            self._fail(exc)
            return
        self._flushed_bytes += len(data)
        self._pending.clear()

    def _fail(self, exc: OSError) -> None:
        """Stop logging (the lock is held)."""
        self.failed = f"{type(exc).__name__}: {exc}"
        self._pending.clear()
        try:
            self._file.close()
        except OSError:
            pass
        try:                           # a record cut in the middle (a short write at the size limit) would read
            os.truncate(self.path, self._flushed_bytes)   # as garbage: back to the last whole flush
        except OSError:
            pass
        if self._on_failure is not None:
            try:
                self._on_failure(self.failed)
            except Exception:          # the caller's sink must never stop the link
                pass

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._flush_locked()
            if not self._file.closed:
                self._file.close()
