"""Run a ControllerCore in a child process and talk to it over JSON lines (no pickle).

Why a child process: ur_rtde's Python bindings keep the GIL inside blocking calls (e.g. the
RTDEControlInterface constructor), so a client and an in-process emulator would deadlock.

Wire format: one JSON object per line. Request ``{"id", "method", "args"}`` on the child's stdin;
reply ``{"id", "ok", "result" | "error"}`` on a private copy of the child's stdout (fd 1 itself is
redirected to stderr in the child so stray prints cannot corrupt the channel). Arrays (camera
frames) travel as ``{"__ndarray__": base64, "dtype", "shape"}``. EOF on stdin stops the child.
"""

from __future__ import annotations

import base64
import json
import os
import select
import subprocess
import sys
import threading
import time

import numpy as np

from sage_jax.runtime.emulator.events import Event

START_TIMEOUT_S = 30.0
CALL_TIMEOUT_S = 30.0


def encode(obj):
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {"__ndarray__": base64.b64encode(a.tobytes()).decode("ascii"), "dtype": str(a.dtype), "shape": list(a.shape)}
    if isinstance(obj, dict):
        return {str(k): encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [encode(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def decode(obj):
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            return np.frombuffer(base64.b64decode(obj["__ndarray__"]), dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    return obj


def _event_to_json(e: Event) -> list:
    return [e.t, e.kind, encode(e.data)]


def _event_from_json(x) -> Event:
    return Event(float(x[0]), str(x[1]), decode(x[2]))


# ---------------------------------------------------------------------------------------------
# child side
def serve(core, infile, outfile) -> None:
    """Answer requests until EOF on infile or a "stop" request. The core must be started."""

    def kinds(args):
        k = args.get("kinds")
        return k if k is None or isinstance(k, str) else list(k)

    ev = core.events
    methods = {
        "state": lambda a: core.state(),
        "trigger_protective_stop": lambda a: core.trigger_protective_stop(),
        "trigger_emergency_stop": lambda a: core.trigger_emergency_stop(),
        "release_emergency_stop": lambda a: core.release_emergency_stop(**a),
        "drop_connections": lambda a: core.drop_connections(**a),
        "allow_connections": lambda a: core.allow_connections(),
        "events": lambda a: [_event_to_json(e) for e in ev.events(kinds(a), a.get("since"))],
        "first": lambda a: _opt(ev.first(kinds(a), a.get("since"))),
        "wait_for": lambda a: _opt(ev.wait_for(kinds(a), float(a["timeout"]), a.get("since"))),
        "count": lambda a: ev.count(kinds(a), a.get("since")),
        "clear_events": lambda a: ev.clear(),
        "recipes": lambda a: core.recipes,
        "scripts": lambda a: [list(s) for s in core.scripts],
        "observe": lambda a: encode(core.arm.observe()),
        "gripper_width": lambda a: float(core.arm.gripper_width()),
        "cpu": lambda a: {"process_time": time.process_time(), "pid": os.getpid()},
        "ping": lambda a: "pong",
    }
    for line in infile:
        line = line.strip()
        if not line:
            continue
        try:
            req = json.loads(line)
        except json.JSONDecodeError as e:
            outfile.write(json.dumps({"id": None, "ok": False, "error": f"bad request: {e}"}) + "\n")
            outfile.flush()
            continue
        rid, method, args = req.get("id"), req.get("method"), req.get("args") or {}
        if method == "stop":
            core.stop()
            outfile.write(json.dumps({"id": rid, "ok": True, "result": None}) + "\n")
            outfile.flush()
            return
        try:
            fn = methods[method]
            reply = {"id": rid, "ok": True, "result": fn(args)}
        except KeyError:
            reply = {"id": rid, "ok": False, "error": f"unknown method {method!r}"}
        except Exception as e:  # report, keep serving
            reply = {"id": rid, "ok": False, "error": f"{type(e).__name__}: {e}"}
        outfile.write(json.dumps(reply) + "\n")
        outfile.flush()
    core.stop()


def _opt(e: Event | None):
    return None if e is None else _event_to_json(e)


def rpc_channel():
    """In the child: (stdin text file, a private stdout file); fd 1 then points at stderr."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return sys.stdin, out


# ---------------------------------------------------------------------------------------------
# parent side
class RemoteCore:
    """Parent-side handle of a child-process controller (methods mirror ControllerCore)."""

    def __init__(self, argv: list[str], env: dict | None = None, pass_fds=()):
        self._argv = argv
        self._env = env
        self._pass_fds = tuple(pass_fds)
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self._next_id = 0
        self.info: dict = {}

    def start(self) -> dict:
        self._proc = subprocess.Popen(
            self._argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None, text=True, bufsize=1, env=self._env,
            pass_fds=self._pass_fds,
        )
        first = self._readline(START_TIMEOUT_S)
        if first is None:
            self.kill()
            raise RuntimeError(f"emulated UR controller: child did not start within {START_TIMEOUT_S:.0f} s ({' '.join(self._argv)})")
        msg = json.loads(first)
        if not msg.get("ok"):
            self.kill()
            raise RuntimeError(f"emulated UR controller failed to start: {msg.get('error')}")
        self.info = msg["result"]
        return self.info

    def _readline(self, timeout: float) -> str | None:
        assert self._proc is not None and self._proc.stdout is not None
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([self._proc.stdout], [], [], min(remaining, 0.5))
            if ready:
                line = self._proc.stdout.readline()
                if line == "":
                    code = self._proc.poll()
                    raise RuntimeError(f"emulated UR controller process exited (code {code}); see its stderr")
                return line
            if self._proc.poll() is not None:
                raise RuntimeError(f"emulated UR controller process exited (code {self._proc.returncode}); see its stderr")

    def call(self, method: str, _timeout: float = CALL_TIMEOUT_S, **args):
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                raise RuntimeError("emulated UR controller process is not running")
            self._next_id += 1
            rid = self._next_id
            assert self._proc.stdin is not None
            self._proc.stdin.write(json.dumps({"id": rid, "method": method, "args": encode(args)}) + "\n")
            self._proc.stdin.flush()
            line = self._readline(_timeout)
            if line is None:
                raise RuntimeError(f"emulated UR controller: no reply to {method!r} within {_timeout:.0f} s")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise RuntimeError(f"emulated UR controller: {method} failed: {reply.get('error')}")
        return decode(reply.get("result"))

    def stop(self, timeout: float = 5.0) -> None:
        if self._proc is None:
            return
        try:
            if self._proc.poll() is None:
                self.call("stop", _timeout=timeout)
        except (RuntimeError, OSError, ValueError):
            pass
        finally:
            try:
                if self._proc.stdin is not None:
                    self._proc.stdin.close()
            except OSError:
                pass
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
            if self._proc.stdout is not None:
                self._proc.stdout.close()
            self._proc = None

    def kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(5.0)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid


class RemoteEventLog:
    """EventLog interface over RPC (same method names and arguments)."""

    def __init__(self, remote: RemoteCore):
        self._r = remote

    @staticmethod
    def _k(kinds):
        return kinds if kinds is None or isinstance(kinds, str) else list(kinds)

    def events(self, kinds=None, since: float | None = None) -> list[Event]:
        return [_event_from_json(x) for x in self._r.call("events", kinds=self._k(kinds), since=since)]

    def first(self, kinds, since: float | None = None) -> Event | None:
        x = self._r.call("first", kinds=self._k(kinds), since=since)
        return None if x is None else _event_from_json(x)

    def wait_for(self, kinds, timeout: float, since: float | None = None) -> Event | None:
        x = self._r.call("wait_for", _timeout=timeout + CALL_TIMEOUT_S, kinds=self._k(kinds), since=since, timeout=timeout)
        return None if x is None else _event_from_json(x)

    def count(self, kinds, since: float | None = None) -> int:
        return int(self._r.call("count", kinds=self._k(kinds), since=since))

    def clear(self) -> None:
        self._r.call("clear_events")
