"""COMMAND_ACK tracking by (source system, command), with retries (AUTOPILOT_MAVLINK.md, ACKs).

A command is re-sent about once a second with `confirmation` incremented until an ACK arrives or the attempts
run out. Only one command per (sysid, command id) is in flight at a time (an ACK carries no other key); later
ones wait in a queue, or replace it (supersede=True, for setpoints where only the newest matters).
Results are numeric MAV_RESULT values; IN_PROGRESS extends the wait without re-sending.
"""

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from dscvf_gcs.link import mav

RETRY_S = 1.0
IN_PROGRESS_WAIT_S = 5.0
_FINISH_LOCK = threading.Lock()


@dataclass
class AckResult:
    command: int
    result: int | None        # MAV_RESULT (0 accepted, 2 denied, 3 unsupported, 4 failed, ...); None: no ACK
    attempts: int = 0
    ok: bool = False          # accepted (and, for set_mode, confirmed by HEARTBEAT)
    confirmed: bool = False   # the vehicle's HEARTBEAT shows the requested state
    detail: str = ""

    @property
    def result_name(self) -> str:
        return mav.result_name(self.result)

    def __bool__(self) -> bool:
        return self.ok


class _Request:
    def __init__(self, sysid, command, build, max_attempts, on_done):
        self.sysid, self.command, self.build = sysid, command, build
        self.max_attempts, self.on_done = max_attempts, on_done
        self.attempts = 0
        self.next_send_mono = 0.0
        self.deadline_mono = None
        self.result: AckResult | None = None
        self.done = threading.Event()


class AckTracker:
    def __init__(self, send: Callable[[int, object], bool], retry_s: float = RETRY_S):
        self._send = send                       # send(sysid, message) -> bool
        self._retry_s = retry_s
        self._lock = threading.Lock()
        self._queues: dict[tuple[int, int], deque] = {}
        self.unmatched_acks = 0

    def submit(self, sysid: int, command: int, build: Callable[[int], object], max_attempts: int = 3,
               on_done: Callable[[AckResult], None] | None = None, supersede: bool = False) -> _Request:
        """Queue a command; build(confirmation) returns the COMMAND_LONG / COMMAND_INT message to send."""
        req = _Request(sysid, command, build, max(1, int(max_attempts)), on_done)
        finished = []
        with self._lock:
            queue = self._queues.setdefault((sysid, command), deque())
            if supersede:
                while queue:
                    old = queue.popleft()
                    finished.append((old, AckResult(command, None, old.attempts, detail="superseded")))
            queue.append(req)
        self._finish(finished)
        self.tick()
        return req

    def wait(self, req: _Request, timeout_s: float) -> AckResult:
        if not req.done.wait(timeout_s):
            self._complete(req, AckResult(req.command, None, req.attempts,
                                          detail=f"no COMMAND_ACK within {timeout_s:.1f} s"))
        return req.result

    def cancel_all(self, sysid: int | None = None) -> None:
        finished = []
        with self._lock:
            for key, queue in self._queues.items():
                if sysid is None or key[0] == sysid:
                    finished += [(r, AckResult(r.command, None, r.attempts, detail="cancelled")) for r in queue]
                    queue.clear()
        self._finish(finished)

    def waiting(self, sysid: int, command: int) -> bool:
        """A command of ours to sysid is sent and not yet acknowledged."""
        with self._lock:
            queue = self._queues.get((int(sysid), int(command)))
            return bool(queue) and queue[0].attempts > 0

    def handle_ack(self, sysid: int, msg) -> None:
        target = getattr(msg, "target_system", 0)
        if target not in (0, mav.GCS_SYSID):
            return      # an ACK for another ground station
        result = int(msg.result)
        with self._lock:
            queue = self._queues.get((sysid, int(msg.command)))
            if not queue or queue[0].attempts == 0:
                self.unmatched_acks += 1
                return
            req = queue[0]
            if result == mav.MAV_RESULT_IN_PROGRESS:
                req.deadline_mono = time.monotonic() + IN_PROGRESS_WAIT_S
                req.next_send_mono = float("inf")
                return
            if result == mav.MAV_RESULT_TEMPORARILY_REJECTED and req.attempts < req.max_attempts:
                req.next_send_mono = time.monotonic() + self._retry_s
                return
            queue.popleft()
        self._finish([(req, AckResult(req.command, result, req.attempts, ok=result == mav.MAV_RESULT_ACCEPTED,
                                      detail=mav.result_name(result)))])
        self.tick()

    def tick(self) -> None:
        """Send due (re)tries and expire requests whose attempts ran out; called often by the link."""
        now = time.monotonic()
        sends, finished = [], []
        with self._lock:
            for queue in self._queues.values():
                if not queue:
                    continue
                req = queue[0]
                if req.deadline_mono is not None and now >= req.deadline_mono:
                    queue.popleft()
                    finished.append((req, AckResult(req.command, None, req.attempts,
                                                    detail=f"no COMMAND_ACK after {req.attempts} attempt(s)")))
                    continue
                if now >= req.next_send_mono and req.attempts < req.max_attempts:
                    req.attempts += 1
                    req.next_send_mono = now + self._retry_s
                    if req.attempts == req.max_attempts:
                        req.deadline_mono = now + self._retry_s
                    sends.append((req, min(req.attempts - 1, 255)))
        for req, confirmation in sends:
            self._send(req.sysid, req.build(confirmation))
        self._finish(finished)

    def _complete(self, req: _Request, result: AckResult) -> None:
        with self._lock:
            queue = self._queues.get((req.sysid, req.command))
            if queue and req in queue:
                queue.remove(req)
        self._finish([(req, result)])

    @staticmethod
    def _finish(items) -> None:
        for req, result in items:
            with _FINISH_LOCK:          # the receiver and a waiting caller may both try to finish a request
                if req.done.is_set():
                    continue
                req.result = result
                req.done.set()
            if req.on_done is not None:
                try:
                    req.on_done(result)
                except Exception:
                    pass
