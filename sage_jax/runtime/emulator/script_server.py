"""Script port 30003: receives URScript text. Whole programs (``def name():`` … ``end`` at column 0,
or ``sec``) go to ``controller.on_program(name, text)``; other lines to
``controller.on_script_command(line)``. Nothing is ever sent back (ur_rtde never reads this port)."""

from __future__ import annotations

import re
import socket

from sage_jax.runtime.emulator.tcp import TcpListener

SCRIPT_PORT = 30003
_PROGRAM_START = re.compile(r"^\s*(def|sec)\s+([A-Za-z_][A-Za-z0-9_]*)\s*\(\s*\)\s*:")
_PROGRAM_END = re.compile(r"^end[ \t]*\r?$", re.M)


def split_programs(buf: str) -> tuple[list[tuple[str, str]], list[str], str]:
    """Split received text into complete (name, program) pairs and single command lines;
    returns (programs, commands, rest_not_yet_complete)."""
    programs, commands = [], []
    while buf:
        stripped = buf.lstrip()
        if not stripped:
            return programs, commands, ""
        m = _PROGRAM_START.match(stripped)
        if m:
            end = _PROGRAM_END.search(stripped, m.end())
            if end is None:
                return programs, commands, stripped
            nl = stripped.find("\n", end.end())
            cut = len(stripped) if nl < 0 else nl + 1
            programs.append((m.group(2), stripped[:cut]))
            buf = stripped[cut:]
            continue
        nl = stripped.find("\n")
        if nl < 0:
            return programs, commands, stripped
        line = stripped[:nl].strip()
        if line:
            commands.append(line)
        buf = stripped[nl + 1 :]
    return programs, commands, ""


class ScriptServer:
    def __init__(self, controller, host: str, port: int = SCRIPT_PORT):
        self._ctrl = controller
        self._listener = TcpListener(host, port, self._handle, "script")

    def start(self) -> None:
        self._listener.start()

    def close(self) -> None:
        self._listener.close()

    def _handle(self, sock: socket.socket) -> None:
        sock.settimeout(0.2)
        closed = self._ctrl.closing_event
        buf = ""
        while not closed.is_set():
            try:
                chunk = sock.recv(65536)
            except (socket.timeout, TimeoutError):
                continue
            if not chunk:
                break
            buf += chunk.decode("utf-8", errors="replace")
            programs, commands, buf = split_programs(buf)
            for name, text in programs:
                self._ctrl.on_program(name, text)
            for line in commands:
                self._ctrl.on_script_command(line)
        if buf.strip():  # connection closed with an unterminated program or line
            self._ctrl.on_script_command(buf.strip())
