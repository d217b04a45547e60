"""Dashboard server on port 29999: line-based text; replies come from the controller."""

from __future__ import annotations

import socket

from sage_jax.runtime.emulator.tcp import TcpListener

DASHBOARD_PORT = 29999
WELCOME = "Connected: Universal Robots Dashboard Server"


class DashboardServer:
    """``controller.dashboard_command(line) -> (reply, close_after)`` answers each line."""

    def __init__(self, controller, host: str, port: int = DASHBOARD_PORT):
        self._ctrl = controller
        self._listener = TcpListener(host, port, self._handle, "dashboard")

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

    def _handle(self, sock: socket.socket) -> None:
        sock.settimeout(0.2)
        sock.sendall((WELCOME + "\n").encode())
        closed = self._ctrl.closing_event
        buf = b""
        while not closed.is_set():
            try:
                chunk = sock.recv(4096)
            except (socket.timeout, TimeoutError):
                continue
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                line = raw.decode("utf-8", errors="replace").strip()
                if not line:
                    continue
                reply, close_after = self._ctrl.dashboard_command(line)
                sock.sendall((reply + "\n").encode())
                if close_after:
                    return
