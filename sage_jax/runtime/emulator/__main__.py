"""Emulated UR controller for dry runs.

  python -m sage_jax.runtime.emulator --host 127.0.0.1 [--version 3.15] [--task push_buttons]

serves dashboard 29999, script 30003 and RTDE 30004 on --host until SIGINT/SIGTERM and logs what
the controller receives. ``--rpc`` is the child-process mode used by ``EmulatedController``.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

from absl import app, flags, logging

FLAGS = flags.FLAGS
flags.DEFINE_string("host", "127.0.0.1", "Address to serve on (a loopback address per instance).")
flags.DEFINE_string("version", "3.15", "Controller version: 3.x (CB3, 125 Hz) or 5.x (e-Series, 500 Hz).")
flags.DEFINE_string("task", None, "Simulator task for the arm (sage_jax.sim.make_env); default: kinematic arm.")
flags.DEFINE_integer("gripper_output", 0, "Digital output (0-7 standard) that closes the sim gripper when high.")
flags.DEFINE_bool("remote_control", True, "Answer 'is in remote control' with true.")
flags.DEFINE_string("serial_number", "20185500001", "Dashboard 'get serial number' reply (numeric).")
flags.DEFINE_float("unlock_delay_s", 0.0, "Refuse 'unlock protective stop' this long after the stop (real robot: 5).")
flags.DEFINE_float("custom_program_s", 0.05, "How long a non-ur_rtde program 'runs' before it ends.")
flags.DEFINE_enum("kinematics", "auto", ["auto", "builtin"], "UR5 kinematics: the simulator's if present, or built-in DH.")
flags.DEFINE_float("status_every_s", 5.0, "Dry-run mode: log a status line this often (0: never).")
flags.DEFINE_integer("arm_bridge_fd", -1, "Child-process mode: socket fd of the parent's arm (see arm_bridge.py).")
flags.DEFINE_bool("rpc", False, "Child-process mode: JSON-lines requests on stdin (used by EmulatedController).")

_QUIET = {"servoL", "servoJ", "speedL", "speedJ", "dashboard", "rtde_recipe", "move_done"}


def _build_core():
    from sage_jax.runtime.emulator.controller import ControllerCore

    arm = None
    if FLAGS.arm_bridge_fd >= 0:
        import socket

        from sage_jax.runtime.emulator.arm_bridge import BridgedArm

        arm = BridgedArm(socket.socket(fileno=FLAGS.arm_bridge_fd))
    elif FLAGS.task:
        from sage_jax.runtime.emulator.sim_arm import make_task_arm

        arm = make_task_arm(FLAGS.task, gripper_output=FLAGS.gripper_output)
    return ControllerCore(
        FLAGS.host,
        arm=arm,
        version=FLAGS.version,
        remote_control=FLAGS.remote_control,
        serial_number=FLAGS.serial_number,
        unlock_delay_s=FLAGS.unlock_delay_s,
        custom_program_s=FLAGS.custom_program_s,
        kinematics=FLAGS.kinematics,
    )


def _rpc_main() -> int:
    from sage_jax.runtime.emulator import remote

    infile, out = remote.rpc_channel()
    try:
        core = _build_core()
        core.start()
    except Exception as e:
        out.write(json.dumps({"id": 0, "ok": False, "error": f"{type(e).__name__}: {e}"}) + "\n")
        out.flush()
        return 1
    out.write(json.dumps({"id": 0, "ok": True, "result": {"host": core.host, "version": list(core.version), "frequency": core.frequency}}) + "\n")
    out.flush()
    signal.signal(signal.SIGTERM, lambda *_: (core.stop(), sys.exit(0)))
    remote.serve(core, infile, out)
    return 0


def _dry_run_main() -> int:
    core = _build_core()
    try:
        core.start()
    except OSError as e:
        logging.error("%s", e)
        return 1
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    logging.info(
        "emulated UR controller %s on %s (dashboard 29999, script 30003, RTDE 30004) at %.0f Hz; arm: %s",
        ".".join(map(str, core.version)), core.host, core.frequency, type(core.arm).__name__,
    )
    since = time.monotonic()
    last_status = since
    try:
        while not done.wait(0.2):
            now = time.monotonic()
            for e in core.events.events(since=since):
                if e.kind not in _QUIET:
                    logging.info("%s %s", e.kind, e.data)
            since = now
            if FLAGS.status_every_s > 0 and now - last_status >= FLAGS.status_every_s:
                last_status = now
                s = core.state()
                n = core.events.count("servoL", since=now - FLAGS.status_every_s)
                logging.info(
                    "status: runtime=%s safety_bits=%#x servoL/s=%.0f tcp=%s overruns=%d",
                    s["runtime_state"], s["safety_status_bits"], n / FLAGS.status_every_s,
                    [round(x, 4) for x in s["tcp_pose"]], s["overruns"],
                )
    finally:
        core.stop()
    return 0


def main(argv) -> int:
    del argv
    return _rpc_main() if FLAGS.rpc else _dry_run_main()


if __name__ == "__main__":
    app.run(lambda argv: sys.exit(main(argv)))
