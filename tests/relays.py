"""UDP relays rig ⇄ GCS on loopback that the SITL tests put between the two: the rig sends to `rig_port`, the relay
forwards to the GCS's port and back to wherever the rig sent from. Subclasses decide what passes (`forward`)."""
import heapq
import random
import socket
import threading
import time


class UdpRelay:
    """Forwards every datagram at once; `forward(data, up)` (up: rig → GCS) is the hook."""

    def __init__(self, gcs_port):
        self.rig_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rig_side.bind(("127.0.0.1", 0))
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        for sock in (self.rig_side, self.gcs_side):
            sock.settimeout(0.05)
        self.gcs_addr, self.rig_addr = ("127.0.0.1", gcs_port), None
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._pump, args=(self.rig_side, True), daemon=True),
                         threading.Thread(target=self._pump, args=(self.gcs_side, False), daemon=True)]

    @property
    def rig_port(self):
        return self.rig_side.getsockname()[1]

    def start(self):
        for th in self._threads:
            th.start()
        return self

    def _pump(self, sock, up):
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if up:
                self.rig_addr = addr
            self.forward(data, up)

    def forward(self, data: bytes, up: bool) -> None:
        self.send(data, up)

    def send(self, data: bytes, up: bool) -> None:
        try:
            if up:
                self.gcs_side.sendto(data, self.gcs_addr)
            elif self.rig_addr is not None:
                self.rig_side.sendto(data, self.rig_addr)
        except OSError:
            pass

    def close(self):
        self._stop.set()
        for th in self._threads:
            th.join(timeout=1.0)
        self.rig_side.close()
        self.gcs_side.close()


class DropRelay(UdpRelay):
    """Drops every packet of one sysid rig → GCS while `drop_sysid` is set (a telemetry loss)."""

    def __init__(self, gcs_port):
        super().__init__(gcs_port)
        self.drop_sysid = None
        self.dropped = 0

    @staticmethod
    def _packets(data):
        i = 0
        while i < len(data):
            if data[i] == 0xFD and i + 10 <= len(data):
                n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
                yield data[i + 5], data[i:i + n]
                i += n
            elif data[i] == 0xFE and i + 6 <= len(data):
                n = 8 + data[i + 1]
                yield data[i + 3], data[i:i + n]
                i += n
            else:
                yield None, data[i:]
                return

    def forward(self, data, up):
        if not up:
            self.send(data, up)
            return
        kept = b""
        for sysid, pkt in self._packets(data):
            if sysid is not None and sysid == self.drop_sysid:
                self.dropped += 1
            else:
                kept += pkt
        if kept:
            self.send(kept, up)


class LossyRelay(UdpRelay):
    """Each datagram, both ways, dropped with probability `loss` (seeded), the rest delivered `delay_s` later."""

    def __init__(self, gcs_port, loss, delay_s, seed=19):
        super().__init__(gcs_port)
        self.loss, self.delay_s = loss, delay_s
        self._rng = random.Random(seed)
        self.relayed = self.dropped = 0
        self._queue, self._cond = [], threading.Condition()
        self._threads.append(threading.Thread(target=self._deliver, daemon=True))

    def forward(self, data, up):
        with self._cond:
            self.relayed += 1
            if self._rng.random() < self.loss:
                self.dropped += 1
                return
            heapq.heappush(self._queue, (time.monotonic() + self.delay_s, self.relayed, up, data))
            self._cond.notify()

    def _deliver(self):
        while not self._stop.is_set():
            with self._cond:
                while not self._queue or self._queue[0][0] > time.monotonic():
                    wait = 0.05 if not self._queue else max(0.0, self._queue[0][0] - time.monotonic())
                    self._cond.wait(wait)
                    if self._stop.is_set():
                        return
                _, _, up, data = heapq.heappop(self._queue)
            self.send(data, up)

    def close(self):
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        super().close()


class TcpTap:
    """One aircraft's TCP endpoint (HOST:PORT) behind a relay on a free loopback port: every byte passes both ways at
    once, and what the client sends toward the aircraft is kept as (arrival wall s, MAVLink message type), parsed
    with pymavlink. `address` is the HOST:PORT to connect to."""

    def __init__(self, upstream: str):
        host, port = upstream.rsplit(":", 1)
        self.upstream = (host, int(port))
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(4)
        self.server.settimeout(0.1)
        self.sent: list[tuple[float, str]] = []       # client → aircraft
        self.sent_bytes = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.server.getsockname()[1]}"

    def start(self) -> "TcpTap":
        self._thread.start()
        return self

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self.server.accept()
            except (socket.timeout, OSError):
                continue
            up = socket.create_connection(self.upstream, timeout=2.0)
            for sock in (client, up):
                sock.settimeout(0.1)
            threading.Thread(target=self._pump, args=(up, client, False), daemon=True).start()
            threading.Thread(target=self._pump, args=(client, up, True), daemon=True).start()

    def _pump(self, src, dst, record: bool) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            if record:
                wall_s = time.time()
                with self._lock:
                    self.sent_bytes += len(data)
                    for msg in parser.parse_buffer(data) or []:
                        command = getattr(msg, "command", None)      # COMMAND_INT / COMMAND_LONG: which one
                        self.sent.append((wall_s, msg.get_type() + ("" if command is None else f":{command}")))
            try:
                dst.sendall(data)
            except OSError:
                break
        for sock in (src, dst):
            try:
                sock.close()
            except OSError:
                pass

    def sent_between(self, start_wall_s: float, end_wall_s: float) -> list[tuple[float, str]]:
        with self._lock:
            return [m for m in self.sent if start_wall_s <= m[0] < end_wall_s]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.server.close()
