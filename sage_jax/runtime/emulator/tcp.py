"""A small threaded TCP listener with SO_REUSEADDR, pausable accept and clean shutdown."""

from __future__ import annotations

import errno
import logging
import socket
import threading
from typing import Callable

log = logging.getLogger(__name__)

_ACCEPT_POLL_S = 0.1
JOIN_TIMEOUT_S = 2.0


class PortInUseError(OSError):
    """The emulator could not bind one of the fixed UR ports."""


class TcpListener:
    """Accepts connections on (host, port) and runs ``handler(sock, listener)`` in a thread each.

    ``pause()`` closes the listening socket (new connects are refused) and ``resume()`` binds it
    again; ``close()`` stops everything and joins the threads with a timeout.
    """

    def __init__(self, host: str, port: int, handler: Callable[[socket.socket], None], name: str):
        self.host, self.port, self.name = host, port, name
        self._handler = handler
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._clients: set[socket.socket] = set()
        self._threads: set[threading.Thread] = set()
        self._closed = threading.Event()
        self._accept_thread: threading.Thread | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        self._bind()
        self._accept_thread = threading.Thread(target=self._accept_loop, name=f"emu-{self.name}-accept", daemon=True)
        self._accept_thread.start()

    def _bind(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            if e.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUseError(
                    e.errno,
                    f"emulated UR controller: cannot bind {self.name} port {self.host}:{self.port} ({e.strerror}). "
                    "Another emulator or controller holds it; use another loopback address (127.0.0.2, 127.0.0.3, …).",
                ) from e
            if e.errno == errno.EADDRNOTAVAIL:
                raise OSError(e.errno, f"emulated UR controller: address {self.host} is not local ({e.strerror})") from e
            raise
        s.listen(8)
        s.settimeout(_ACCEPT_POLL_S)
        with self._lock:
            self._sock = s

    def pause(self) -> None:
        """Stop listening: connection attempts are refused until resume()."""
        with self._lock:
            s, self._sock = self._sock, None
        if s is not None:
            s.close()

    def resume(self) -> None:
        with self._lock:
            listening = self._sock is not None
        if not listening and not self._closed.is_set():
            self._bind()

    def drop_clients(self) -> int:
        """Close every accepted connection (the peer sees a reset/EOF). Returns how many."""
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            _hard_close(c)
        return len(clients)

    def close(self) -> None:
        self._closed.set()
        self.pause()
        self.drop_clients()
        if self._accept_thread is not None:
            self._accept_thread.join(JOIN_TIMEOUT_S)
        with self._lock:
            threads = list(self._threads)
        for t in threads:
            t.join(JOIN_TIMEOUT_S)

    # -- internals -------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self._closed.is_set():
            with self._lock:
                s = self._sock
            if s is None:
                self._closed.wait(_ACCEPT_POLL_S)
                continue
            try:
                conn, _ = s.accept()
            except (socket.timeout, TimeoutError):
                continue
            except OSError:
                if not self._closed.is_set():
                    self._closed.wait(0.01)  # listener was paused/closed under us
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            t = threading.Thread(target=self._run_client, args=(conn,), name=f"emu-{self.name}-conn", daemon=True)
            with self._lock:
                self._clients.add(conn)
                self._threads.add(t)
            t.start()

    def _run_client(self, conn: socket.socket) -> None:
        try:
            self._handler(conn)
        except OSError:
            pass  # peer went away or we closed the socket
        except Exception:  # a bug in a handler must not kill the emulator silently
            log.exception("emulated UR controller: %s connection handler failed", self.name)
        finally:
            _hard_close(conn)
            with self._lock:
                self._clients.discard(conn)
                self._threads.discard(threading.current_thread())

    @property
    def closed(self) -> bool:
        return self._closed.is_set()


def _hard_close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass


def recv_exact(sock: socket.socket, n: int, closed: threading.Event | None = None) -> bytes:
    """Read exactly n bytes; raises ConnectionError on EOF. Socket timeouts are retried until
    ``closed`` is set (the socket has a short timeout so shutdown is noticed)."""
    buf = bytearray()
    while len(buf) < n:
        try:
            chunk = sock.recv(n - len(buf))
        except (socket.timeout, TimeoutError):
            if closed is not None and closed.is_set():
                raise ConnectionError("emulator closing")
            continue
        if not chunk:
            raise ConnectionError("peer closed the connection")
        buf += chunk
    return bytes(buf)
