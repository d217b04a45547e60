"""ur_rtde's control script (``rtde_control.script``) as a register state machine.

The real script loops once per controller cycle: ``cmd = input_int_register_0``.
* realtime commands (servoL, servoJ, speedL, …) are processed every cycle, then "ready"
  (output_int_register_0 = 1);
* cmd 0 clears the executing flag and signals ready;
* any other command is processed once (edge-triggered), then "done" (output_int_register_0 = 2),
  for blocking moves only after the motion has finished; the client then sends 0 and waits for 1;
* 255 (stopScript) ends the program without "done".
Results go to output_int_register_1 (booleans) and output_double_register_0..5 (poses, joints).
Unknown commands are acknowledged with "done". Register offsets (FLAG_UPPER_RANGE_REGISTERS) are
read from the uploaded script text.
"""

from __future__ import annotations

import re

import numpy as np

from sage_jax.runtime.emulator import motion, pose_math

MARKER_RE = re.compile(r"RTDE Control Script Loaded \(([^)]*)\)")

REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

COMMAND_NAMES = {
    1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 6: "forceMode", 7: "forceModeStop", 8: "zeroFtSensor",
    9: "speedJ", 10: "speedL", 11: "servoJ", 12: "servoC", 15: "speedStop", 16: "servoStop", 17: "setPayload",
    18: "teachMode", 19: "endTeachMode", 24: "servoL", 25: "toolContact", 26: "getStepTime",
    27: "getActualJointPositionsHistory", 28: "getTargetWaypoint", 29: "setTcp", 30: "getInverseKinematics",
    31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ", 35: "setWatchdog", 36: "isPoseWithinSafetyLimits",
    37: "isJointsWithinSafetyLimits", 38: "getJointTorques", 39: "poseTrans", 40: "getTCPOffset",
    43: "getForwardKinematics", 44: "getForwardKinematics", 45: "movePath", 46: "getInverseKinematics",
    47: "isSteady", 58: "getActualToolFlangePose", 60: "getInverseKinematicsHasSolution",
    61: "getInverseKinematicsHasSolution", 255: "stopScript",
}

DONE, BUSY, HALT, END = "done", "busy", "halt", "end"


def describe_command(cmd: int, ints, dbls) -> tuple[str, dict]:
    """Event-log kind and arguments of a command, from the (offset-adjusted) input registers."""
    name = COMMAND_NAMES.get(cmd)
    d6 = [float(x) for x in dbls[0:6]]
    if cmd == 24:
        return name, {"pose": d6, "time": float(dbls[8]), "lookahead_time": float(dbls[9]), "gain": float(dbls[10])}
    if cmd == 11:
        return name, {"q": d6, "time": float(dbls[8]), "lookahead_time": float(dbls[9]), "gain": float(dbls[10])}
    if cmd in (9, 10):
        return name, {"xd": d6, "acceleration": float(dbls[6]), "time": float(dbls[7])}
    if cmd in (1, 2, 3, 4):
        key = "q" if cmd in (1, 4) else "pose"
        return name, {key: d6, "speed": float(dbls[6]), "acceleration": float(dbls[7]), "asynchronous": bool(ints[1])}
    if cmd in (15, 16, 33, 34):
        return name, {"a": float(dbls[0])}
    if cmd == 35:
        return name, {"frequency": float(dbls[0])}
    if cmd in (36, 46, 60):
        return name, {"pose": d6}
    if cmd == 37:
        return name, {"q": d6}
    if name is None:
        return "cmd", {"id": int(cmd)}
    return name, {}


class ControlScript:
    """One running instance of the uploaded control script. ``step(dt)`` runs one cycle and is
    called by the controller with its lock held; it returns END when the program finished."""

    def __init__(self, ctrl, text: str):
        self.ctrl = ctrl
        m = MARKER_RE.search(text)
        self.marker = m.group(0) if m else None
        self.off_int = _int_setting(text, "reg_offset_int")
        self.off_dbl = _int_setting(text, "reg_offset_float")
        self.executing = False
        self._started = False
        self._blocking: object | None = None  # motion the main loop is blocked on
        self._async: object | None = None  # motion running in the script's move thread
        self._speed: tuple[str, np.ndarray] | None = None
        self._speed_target: np.ndarray | None = None
        self._async_count = 0
        self._async_op = 0
        self.tcp_offset = np.zeros(6)

    # -- register helpers ------------------------------------------------------------------
    def _ii(self, i: int) -> int:
        return self.ctrl.in_int[i + self.off_int]

    def _id(self, i: int) -> float:
        return self.ctrl.in_dbl[i + self.off_dbl]

    def _vec(self, i: int, n: int = 6) -> np.ndarray:
        return np.array([self._id(i + k) for k in range(n)], dtype=float)

    def _out_int(self, i: int, v: int) -> None:
        self.ctrl.out_int[i + self.off_int] = int(v)

    def _out_vec(self, i: int, values) -> None:
        for k, v in enumerate(values):
            self.ctrl.out_dbl[i + k + self.off_dbl] = float(v)

    def _ready(self) -> None:
        self._out_int(0, 1)

    def _done(self) -> None:
        self._out_int(0, 2)

    def _async_progress(self, value: int) -> None:
        self._async_count += 1
        if self._async_count > 127:
            self._async_count = 0
        if value == 0:
            self._async_op = (self._async_op + 1) % 128
        reg = self._async_count * 65536 + self._async_op * 16777216
        if value >= 0:
            reg += (value & 0x7FFF) + 32768
        self._out_int(2, reg)

    # -- main loop -------------------------------------------------------------------------
    def step(self, dt: float) -> str | None:
        if not self._started:
            self._started = True
            self._async_progress(-1)  # reset_async_progress()
            self._ready()
            return None
        if self._async is not None and self._async.step(dt):
            self._async = None
            self._async_progress(-1)
            self.ctrl.events.add("move_done", asynchronous=True)
        if self._speed is not None:
            self._step_speed(dt)
        if self._blocking is not None:
            if self._blocking.step(dt):
                self._blocking = None
                self.ctrl.events.add("move_done", asynchronous=False)
                self._done()
            return None
        cmd = self._ii(0)
        if cmd in REALTIME_COMMANDS:
            self._realtime(cmd)
            if self.ctrl.program is self:  # a script error may have ended the program
                self._ready()
            return None
        if cmd == 0:
            self.executing = False
            self._ready()
            return None
        if self.executing:
            return None
        self.executing = True
        result = self._process(cmd)
        if result == END:
            return END
        if result == DONE:
            self._done()
        return None

    def halt_motion(self) -> None:
        """Kill servo/speed/move threads (protective stop, e-stop, program end)."""
        self._blocking = self._async = None
        self._speed = None

    # -- realtime commands -------------------------------------------------------------------
    def _realtime(self, cmd: int) -> None:
        c = self.ctrl
        if cmd == 24:  # servoL
            self._speed = None
            c.set_arm_target(self._vec(0), source="servoL")
        elif cmd == 11:  # servoJ
            self._speed = None
            q = self._vec(0)
            if np.all(np.isfinite(q)):
                c.set_arm_target(c.kinematics.fk(q), source="servoJ")
            else:
                c.script_error(f"servoJ: non-finite joint target {q.tolist()}")
        elif cmd in (9, 10):  # speedJ / speedL
            xd = self._vec(0)
            if not np.all(np.isfinite(xd)):
                c.script_error(f"speed command: non-finite speed {xd.tolist()}")
                return
            if self._speed is None:
                self._speed_target = c.arm.tcp_pose() if cmd == 10 else c.arm.joint_positions()
            self._speed = ("L" if cmd == 10 else "J", xd)
        elif cmd == 26:  # getStepTime
            self._out_vec(0, [c.period])
        elif cmd == 58:  # getActualToolFlangePose
            self._out_vec(0, c.arm.tcp_pose())
        # other realtime commands (force mode, torques, dynamics queries): no effect

    def _step_speed(self, dt: float) -> None:
        kind, xd = self._speed
        t = self._speed_target
        if kind == "L":
            rot = pose_math.rotvec_to_matrix(xd[3:] * dt) @ pose_math.rotvec_to_matrix(t[3:])
            self._speed_target = np.concatenate([t[:3] + xd[:3] * dt, pose_math.matrix_to_rotvec(rot)])
            self.ctrl.set_arm_target(self._speed_target, source="speedL")
        else:
            self._speed_target = t + xd * dt
            self.ctrl.set_arm_target(self.ctrl.kinematics.fk(self._speed_target), source="speedJ")

    # -- edge-triggered commands -----------------------------------------------------------
    def _process(self, cmd: int) -> str:
        c = self.ctrl
        if cmd in (1, 2, 3, 4):
            return self._move(cmd)
        if cmd in (15, 16, 33, 34):  # speedStop, servoStop, stopL, stopJ
            self.halt_motion()
            c.arm_stop()
            return DONE
        if cmd == 31:  # triggerProtectiveStop
            c.protective_stop("triggerProtectiveStop")
            return HALT
        if cmd == 35:  # setWatchdog
            c.set_watchdog(self._id(0), register=f"input_int_register_{self.off_int}")
            return DONE
        if cmd == 36:
            self._out_int(1, 1 if c.pose_within_limits(self._vec(0)) else 0)
            return DONE
        if cmd == 37:
            self._out_int(1, 1 if c.joints_within_limits(self._vec(0)) else 0)
            return DONE
        if cmd == 43:  # FK at the current joints
            self._out_vec(0, c.arm.tcp_pose())
            return DONE
        if cmd == 44:  # FK of given q and tcp offset
            q, off = self._vec(0), self._vec(6)
            flange = c.kinematics.fk(q)
            self._out_vec(0, pose_math.pose_trans(flange, off) if np.any(off) else flange)
            return DONE
        if cmd in (30, 46, 60, 61):  # IK / IK-has-solution
            q_near = self._vec(6) if cmd in (30, 61) and np.any(self._vec(6)) else c.arm.joint_positions()
            pose = self._vec(0)
            ok = pose_math.is_finite_pose(pose)
            q, ok = c.kinematics.ik(pose, q_near) if ok else (q_near, False)
            if cmd in (30, 46):
                self._out_vec(0, q)
            else:
                self._out_int(1, 1 if ok else 0)
            return DONE
        if cmd == 39:  # poseTrans
            self._out_vec(0, pose_math.pose_trans(self._vec(0), self._vec(6)))
            return DONE
        if cmd == 29:  # setTcp
            self.tcp_offset = self._vec(0)
            return DONE
        if cmd == 40:  # getTCPOffset
            self._out_vec(0, self.tcp_offset)
            return DONE
        if cmd == 47:  # isSteady
            self._out_int(1, 1 if float(np.max(np.abs(c.arm.joint_velocities()))) < 1e-3 else 0)
            return DONE
        if cmd == 255:  # stopScript
            return END
        return DONE  # anything else: acknowledged

    def _move(self, cmd: int) -> str:
        c = self.ctrl
        target = self._vec(0)
        speed, accel = self._id(6), self._id(7)
        asynchronous = bool(self._ii(1))
        if not np.all(np.isfinite(target)) or not np.isfinite(speed) or not np.isfinite(accel):
            c.script_error(f"{COMMAND_NAMES[cmd]}: non-finite arguments")
            return HALT
        set_target = lambda p: c.set_arm_target(p, source=COMMAND_NAMES[cmd])  # noqa: E731
        q_now = c.arm.joint_positions()
        if cmd == 2:  # moveJ_IK
            target, ok = c.kinematics.ik(target, q_now)
            if not ok:
                c.script_error("moveJ_IK: no inverse kinematics solution")
                return HALT
        if cmd in (1, 2):
            m = motion.JointMotion(set_target, c.arm.tcp_pose, c.kinematics.fk, q_now, target, speed, accel)
        else:
            goal = c.kinematics.fk(target) if cmd == 4 else target
            m = motion.LinearMotion(set_target, c.arm.tcp_pose, goal, speed, accel)
        self._speed = None
        if asynchronous:
            self._async = m
            self._async_progress(0)
            return DONE
        self._async = None
        self._blocking = m
        return BUSY


def _int_setting(text: str, name: str) -> int:
    """ur_rtde 1.6.5 injects the register offset as ``global name = # comment\n<value>...``
    (the value lands at the start of the next line); older scripts have ``name = <value>``."""
    m = re.search(rf"global {name}\s*=\s*(\d+)", text) or re.search(rf"global {name}\s*=[^\n]*\n(\d+)", text)
    return int(m.group(1)) if m else 0
