"""Bridge an Arm object living in the *parent* process to a controller in a child process.

Used when ``EmulatedController`` is given an arm object (e.g. ``SimTaskArm(env)``) and the test
process also runs ur_rtde (whose constructors hold the GIL, so the protocol servers must be in
another process). The child's ``BridgedArm`` sends one message per controller tick over a socket
pair; the parent's ``ArmBridgeHost`` thread applies it to the real arm (target / stop / digital
outputs, then ``advance(dt)``) and sends back the state. If the parent is briefly stalled (GIL held
by a ur_rtde constructor), ticks queue up and are applied in order afterwards, so physics time
stays equal to controller time; the child reads the newest state it has (at most a few ticks old).
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import threading

import numpy as np

log = logging.getLogger(__name__)

# child → parent: dt, op (0 none, 1 target, 2 stop), target pose, digital output bits
TICK = struct.Struct(">dB6dQ")
# parent → child: tcp pose, joint positions, joint velocities
STATE = struct.Struct(">18d")
OP_NONE, OP_TARGET, OP_STOP = 0, 1, 2
_FIRST_STATE_TIMEOUT_S = 10.0


def _recv_into(sock: socket.socket, buf: bytearray) -> bool:
    """Append what is available; False on EOF."""
    try:
        chunk = sock.recv(65536)
    except (BlockingIOError, InterruptedError, socket.timeout, TimeoutError):
        return True
    if not chunk:
        return False
    buf += chunk
    return True


class BridgedArm:
    """Child side: implements the Arm protocol by messaging the parent's arm."""

    def __init__(self, sock: socket.socket):
        self._sock = sock
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._buf = bytearray()
        sock.settimeout(_FIRST_STATE_TIMEOUT_S)
        while len(self._buf) < STATE.size:
            try:
                chunk = sock.recv(65536)
            except (socket.timeout, TimeoutError):
                raise RuntimeError("emulated UR controller: no initial state from the parent's arm within 10 s") from None
            if not chunk:
                raise RuntimeError("emulated UR controller: arm bridge closed before the initial state")
            self._buf += chunk
        sock.setblocking(False)
        self._state = np.zeros(18)
        self._drain()
        self._op, self._target, self._do_bits = OP_NONE, self._state[:6].copy(), 0
        self._pending_dt = 0.0
        self.connected = True

    def _drain(self) -> None:
        if not _recv_into(self._sock, self._buf):
            self.connected = False
        n = len(self._buf) // STATE.size
        if n:
            last = self._buf[(n - 1) * STATE.size : n * STATE.size]
            self._state = np.array(STATE.unpack(last))
            del self._buf[: n * STATE.size]

    def set_servo_target(self, pose6) -> None:
        pose = np.asarray(pose6, dtype=float).reshape(6)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"non-finite servo target {pose.tolist()}")
        self._op, self._target = OP_TARGET, pose.copy()

    def stop(self) -> None:
        self._op = OP_STOP
        self._target = self._state[:6].copy()

    def set_digital_out(self, index: int, level: bool) -> None:
        if 0 <= index < 64:
            self._do_bits = (self._do_bits | (1 << index)) if level else (self._do_bits & ~(1 << index))

    def advance(self, dt: float) -> None:
        self._pending_dt += dt
        msg = TICK.pack(self._pending_dt, self._op, *self._target, self._do_bits)
        try:
            self._sock.send(msg)
        except (BlockingIOError, InterruptedError):
            return  # parent far behind: fold this tick's dt into the next message
        except OSError:
            self.connected = False
            return
        self._pending_dt = 0.0
        self._op = OP_NONE
        self._drain()

    def tcp_pose(self) -> np.ndarray:
        return self._state[:6].copy()

    def joint_positions(self) -> np.ndarray:
        return self._state[6:12].copy()

    def joint_velocities(self) -> np.ndarray:
        return self._state[12:18].copy()


class ArmBridgeHost:
    """Parent side: a thread stepping the real arm as the child's ticks arrive."""

    def __init__(self, arm, sock: socket.socket):
        self.arm = arm
        self._sock = sock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emu-arm-bridge", daemon=True)
        self.error: BaseException | None = None
        self.ticks = 0

    def start(self) -> None:
        self._send_state()
        self._thread.start()

    def _send_state(self) -> None:
        s = np.concatenate([
            np.asarray(self.arm.tcp_pose(), dtype=float).reshape(6),
            np.asarray(self.arm.joint_positions(), dtype=float).reshape(6),
            np.asarray(self.arm.joint_velocities(), dtype=float).reshape(6),
        ])
        self._sock.sendall(STATE.pack(*s))

    def _run(self) -> None:
        buf = bytearray()
        do_bits = 0
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._sock], [], [], 0.2)
                if not ready:
                    continue
                if not _recv_into(self._sock, buf):
                    return
                n = len(buf) // TICK.size
                for k in range(n):
                    dt, op, *rest = TICK.unpack_from(buf, k * TICK.size)
                    target, bits = rest[:6], int(rest[6])
                    if op == OP_TARGET:
                        self.arm.set_servo_target(np.array(target))
                    elif op == OP_STOP:
                        self.arm.stop()
                    if bits != do_bits:
                        for i in range(64):
                            if (bits ^ do_bits) & (1 << i):
                                self.arm.set_digital_out(i, bool(bits & (1 << i)))
                        do_bits = bits
                    self.arm.advance(dt)
                    self.ticks += 1
                del buf[: n * TICK.size]
                if n:
                    self._send_state()
        except (OSError, ConnectionError):
            return  # child went away
        except Exception as e:  # the arm failed: record it, the child's state goes stale
            self.error = e
            log.exception("emulated UR controller: the arm raised in the bridge thread")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self._sock.close()
        except OSError:
            pass
