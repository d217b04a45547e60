"""RTDE server on port 30004 (protocol version 2).

Per connection: protocol/version negotiation, output and input recipes with ids handed out in
order (outputs and inputs counted separately, starting at 1), START/PAUSE, client data packages.
Input variables belong to the connection that registered them (another connection gets IN_USE).
Output packages are sent by the controller's physics thread via ``publish()`` at each recipe's
requested frequency (capped at the controller rate).
"""

from __future__ import annotations

import logging
import re
import socket
import struct
import threading

from sage_jax.runtime.emulator import rtde_protocol as rp
from sage_jax.runtime.emulator.tcp import TcpListener, recv_exact

log = logging.getLogger(__name__)

RTDE_PORT = 30004
_SOCKET_TIMEOUT_S = 0.2
_REGISTER_RE = re.compile(r"^(input|output)_(int|double)_register_(\d+)$")


def _default(type_name: str):
    code, n = rp.TYPE_CODES[type_name]
    zero = 0.0 if code.endswith("d") else (False if code == "?" else 0)
    return zero if n == 1 else (zero,) * n


def make_getter(name: str, type_name: str):
    """Function snapshot → value of ``name``. Registers come from the snapshot's register tuples
    (``_ii``, ``_id``, ``_oi``, ``_od``); everything else by name with a typed zero default."""
    m = _REGISTER_RE.match(name)
    if m:
        key = "_" + m.group(1)[0] + m.group(2)[0]
        idx = int(m.group(3))
        return lambda s: s[key][idx]
    default = _default(type_name)
    return lambda s: s.get(name, default)


class _OutputRecipe:
    def __init__(self, recipe: rp.Recipe, frequency: float, controller_rate: float):
        self.recipe = recipe
        self.frequency = min(frequency, controller_rate) if frequency > 0 else controller_rate
        self.period = 1.0 / self.frequency
        self.getters = [make_getter(n, t) for n, t in zip(recipe.names, recipe.types)]
        self.next_due = 0.0


class RTDEConnection:
    def __init__(self, sock: socket.socket, number: int):
        self.sock = sock
        self.number = number
        self.send_lock = threading.Lock()
        self.outputs: list[_OutputRecipe] = []
        self.inputs: dict[int, rp.Recipe] = {}
        self.started = False
        self.protocol_version = 2
        self.owned: set[str] = set()
        self.alive = True
        self.skipped = 0  # output packages not sent because the client was not reading

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.sock.sendall(data)

    def send_nowait(self, data: bytes) -> bool:
        """Send unless the client's receive window is full (then skip the package, as a
        controller short of resources does); never blocks the physics thread for long."""
        with self.send_lock:
            try:
                n = self.sock.send(data, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                self.skipped += 1
                return False
            if n < len(data):  # rare partial write: finish it to keep the framing
                self.sock.sendall(data[n:])
            return True


class RTDEServer:
    """Hooks into the controller (all called without the server lock held):

    ``controller.version`` (major, minor, bugfix, build); ``controller.frequency`` (Hz);
    ``controller.on_rtde_inputs(conn, values: dict)``; ``controller.on_rtde_event(kind, **data)``.
    """

    def __init__(self, controller, host: str, port: int = RTDE_PORT):
        self._ctrl = controller
        self._lock = threading.Lock()
        self._conns: list[RTDEConnection] = []
        self._owners: dict[str, RTDEConnection] = {}
        self._count = 0
        self.recipe_log: list[dict] = []  # every setup request: connection, kind, id, names, types
        self._listener = TcpListener(host, port, self._handle, "rtde")

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        self._listener.start()

    def close(self) -> None:
        self._listener.close()

    def drop(self, refuse: bool) -> int:
        if refuse:
            self._listener.pause()
        return self._listener.drop_clients()

    def allow(self) -> None:
        self._listener.resume()

    @property
    def connections(self) -> list[RTDEConnection]:
        with self._lock:
            return list(self._conns)

    # -- publishing (physics thread) ------------------------------------------------------
    def publish(self, snapshot: dict, now: float) -> None:
        with self._lock:
            conns = [c for c in self._conns if c.started and c.outputs]
        tick = self._ctrl.period
        for conn in conns:
            for out in conn.outputs:
                if now + 0.5 * tick < out.next_due:
                    continue
                out.next_due = out.next_due + out.period if out.next_due > now - out.period else now + out.period
                try:
                    conn.send_nowait(out.recipe.pack([g(snapshot) for g in out.getters]))
                except (OSError, struct.error) as e:
                    if isinstance(e, struct.error):
                        log.error("emulated UR controller: cannot pack recipe %s: %s", out.recipe.names, e)
                    self._kill(conn)
                    break

    def _kill(self, conn: RTDEConnection) -> None:
        try:
            conn.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    # -- one client ------------------------------------------------------------------------
    def _handle(self, sock: socket.socket) -> None:
        sock.settimeout(_SOCKET_TIMEOUT_S)
        with self._lock:
            self._count += 1
            conn = RTDEConnection(sock, self._count)
            self._conns.append(conn)
        self._ctrl.on_rtde_event("rtde_connect", connection=conn.number)
        closed = self._ctrl.closing_event
        try:
            while not closed.is_set():
                size, ptype = rp.HEADER.unpack(recv_exact(sock, rp.HEADER.size, closed))
                if size < rp.HEADER.size:
                    raise ConnectionError(f"bad RTDE package size {size}")
                payload = recv_exact(sock, size - rp.HEADER.size, closed) if size > rp.HEADER.size else b""
                self._dispatch(conn, ptype, payload)
        except ConnectionError:
            pass
        finally:
            conn.alive = False
            conn.started = False
            with self._lock:
                if conn in self._conns:
                    self._conns.remove(conn)
                for name in conn.owned:
                    if self._owners.get(name) is conn:
                        del self._owners[name]
            self._ctrl.on_rtde_event("rtde_disconnect", connection=conn.number)

    def _dispatch(self, conn: RTDEConnection, ptype: int, payload: bytes) -> None:
        if ptype == rp.DATA_PACKAGE:
            if not payload:
                return
            recipe = conn.inputs.get(payload[0])
            if recipe is None or len(payload) != recipe.struct.size:
                self._ctrl.on_rtde_event("rtde_bad_package", connection=conn.number, recipe_id=payload[0], size=len(payload))
                return
            self._ctrl.on_rtde_inputs(conn, recipe.unpack(payload))
        elif ptype == rp.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            accepted = version == 2
            if accepted:
                conn.protocol_version = version
            conn.send(rp.frame(rp.REQUEST_PROTOCOL_VERSION, bytes([1 if accepted else 0])))
        elif ptype == rp.GET_URCONTROL_VERSION:
            conn.send(rp.frame(rp.GET_URCONTROL_VERSION, struct.pack(">IIII", *self._ctrl.version)))
        elif ptype == rp.SETUP_OUTPUTS:
            (freq,) = struct.unpack(">d", payload[:8])
            names = rp.split_names(payload[8:])
            types = [rp.FIELD_TYPES.get(n, "NOT_FOUND") for n in names]
            ok = bool(names) and "NOT_FOUND" not in types
            rid = len(conn.outputs) + 1 if ok else 0
            if ok:
                out = _OutputRecipe(rp.Recipe(rid, names, types), freq, self._ctrl.frequency)
                conn.outputs.append(out)
            self._log_recipe(conn, "output", rid, names, types, frequency=freq)
            conn.send(rp.frame(rp.SETUP_OUTPUTS, bytes([rid]) + ",".join(types).encode()))
        elif ptype == rp.SETUP_INPUTS:
            names = rp.split_names(payload)
            with self._lock:
                types = []
                for n in names:
                    if n not in rp.INPUT_NAMES:
                        types.append("NOT_FOUND")
                    elif self._owners.get(n, conn) is not conn:
                        types.append("IN_USE")
                    else:
                        types.append(rp.FIELD_TYPES[n])
                ok = bool(names) and all(t in rp.TYPE_CODES for t in types)
                rid = 0
                if ok:
                    rid = len(conn.inputs) + 1
                    conn.inputs[rid] = rp.Recipe(rid, names, types)
                    for n in names:
                        self._owners[n] = conn
                        conn.owned.add(n)
            self._log_recipe(conn, "input", rid, names, types)
            conn.send(rp.frame(rp.SETUP_INPUTS, bytes([rid]) + ",".join(types).encode()))
        elif ptype == rp.START:
            conn.started = bool(conn.outputs)
            for out in conn.outputs:
                out.next_due = 0.0
            conn.send(rp.frame(rp.START, bytes([1 if conn.started else 0])))
            self._ctrl.on_rtde_event("rtde_start", connection=conn.number, accepted=conn.started)
        elif ptype == rp.PAUSE:
            conn.started = False
            conn.send(rp.frame(rp.PAUSE, bytes([1])))
        elif ptype == rp.TEXT_MESSAGE:
            pass
        else:
            self._ctrl.on_rtde_event("rtde_unknown_package", connection=conn.number, type=ptype)

    def _log_recipe(self, conn: RTDEConnection, kind: str, rid: int, names, types, **extra) -> None:
        entry = {"connection": conn.number, "direction": kind, "id": rid, "names": list(names), "types": list(types), **extra}
        with self._lock:
            self.recipe_log.append(entry)
        self._ctrl.on_rtde_event("rtde_recipe", **entry)
