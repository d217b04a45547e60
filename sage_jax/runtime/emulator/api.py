"""EmulatedController: the public handle, over a child-process core (default) or an in-process one."""

from __future__ import annotations

import os
import sys
import time
from typing import Callable

import numpy as np

import sage_jax
from sage_jax.runtime.emulator import remote
from sage_jax.runtime.emulator.controller import ControllerCore, parse_version
from sage_jax.runtime.emulator.events import Event, poll_until


class EmulatedController:
    """An emulated UR controller on ``host`` (dashboard 29999, script 30003, RTDE 30004).

    arm: None or "kinematic" (built-in ``KinematicArm`` in the child), or an ``Arm`` object that
      stays in this process (e.g. ``SimTaskArm(env)``, so a camera/test can share the env): the
      controller runs in the child and a thread here steps the arm once per controller tick
      (``arm_bridge.py``).
    task: a simulator task name (e.g. "push_buttons"): ``SimTaskArm(make_env(task))`` built in the
      child (its camera frames then come from ``observe()``).
    in_process: run the protocol servers and controller as threads in *this* process. Only for
      clients in another process: ur_rtde's constructors hold the GIL, so a ur_rtde client in the
      same process as an in-process controller deadlocks. Default False.
    kinematics: "auto" (``sage_jax.sim.ur5_kinematics`` if present, else built-in UR5 DH) or
      "builtin" (cheaper per tick) for the kinematic arm and the FK/IK commands.
    Other options go to ``ControllerCore``: remote_control, serial_number, unlock_delay_s,
    custom_program_s; gripper_output (DO index driving the sim gripper, default 0).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        arm=None,
        version=(3, 15, 0),
        *,
        task: str | None = None,
        gripper_output: int = 0,
        in_process: bool | None = None,
        remote_control: bool = True,
        serial_number: str = "20185500001",
        unlock_delay_s: float = 0.0,
        custom_program_s: float = 0.05,
        kinematics: str = "auto",
    ):
        self.host = host
        self.version = parse_version(version)
        self.frequency = 125.0 if self.version[0] <= 3 else 500.0
        self.period = 1.0 / self.frequency
        arm_is_object = arm is not None and not isinstance(arm, str)
        if isinstance(arm, str) and arm != "kinematic":
            raise ValueError(f"arm must be None, 'kinematic' or an Arm object, got {arm!r} (use task=... for the simulator)")
        if arm_is_object and task is not None:
            raise ValueError("give either an arm object or task=..., not both")
        self.in_process = bool(in_process)
        self.arm = arm if arm_is_object else None
        self._bridge = None
        options = dict(remote_control=remote_control, serial_number=serial_number, unlock_delay_s=unlock_delay_s,
                       custom_program_s=custom_program_s, kinematics=kinematics)
        self._core: ControllerCore | None = None
        self._remote: remote.RemoteCore | None = None
        if in_process:
            if task is not None and arm is None:
                from sage_jax.runtime.emulator.sim_arm import make_task_arm

                arm = make_task_arm(task, gripper_output=gripper_output)
            self._core = ControllerCore(host, arm=arm if arm_is_object else None, version=self.version, **options)
            self.events = self._core.events
        else:
            argv = [sys.executable, "-m", "sage_jax.runtime.emulator", "--rpc", f"--host={host}",
                    f"--version={'.'.join(map(str, self.version))}", f"--gripper_output={gripper_output}",
                    f"--remote_control={'true' if remote_control else 'false'}", f"--serial_number={serial_number}",
                    f"--unlock_delay_s={unlock_delay_s}", f"--custom_program_s={custom_program_s}",
                    f"--kinematics={kinematics}"]
            if task:
                argv.append(f"--task={task}")
            pass_fds = ()
            if arm_is_object:
                import socket

                from sage_jax.runtime.emulator.arm_bridge import ArmBridgeHost

                mine, theirs = socket.socketpair()
                self._bridge = ArmBridgeHost(arm, mine)
                self._bridge_fd = theirs
                argv.append(f"--arm_bridge_fd={theirs.fileno()}")
                pass_fds = (theirs.fileno(),)
            env = dict(os.environ)
            root = os.path.dirname(os.path.dirname(os.path.abspath(sage_jax.__file__)))
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
            self._remote = remote.RemoteCore(argv, env, pass_fds=pass_fds)
            self.events = remote.RemoteEventLog(self._remote)

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> "EmulatedController":
        if self._core is not None:
            self._core.start()
            return self
        if self._bridge is not None:
            self._bridge.start()  # sends the initial arm state the child waits for
        try:
            self._remote.start()
        except Exception:
            if self._bridge is not None:
                self._bridge.close()
            raise
        finally:
            if self._bridge is not None:
                self._bridge_fd.close()  # the child has its copy
        return self

    def stop(self) -> None:
        if self._core is not None:
            self._core.stop()
            return
        self._remote.stop()
        if self._bridge is not None:
            self._bridge.close()
            if self._bridge.error is not None:
                raise RuntimeError(f"emulated UR controller: the arm failed during the run: {self._bridge.error!r}") from self._bridge.error

    def __enter__(self) -> "EmulatedController":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _call(self, method: str, **args):
        if self._core is not None:
            return getattr(self._core, method)(**args)
        return self._remote.call(method, **args)

    # -- fault injection --------------------------------------------------------------------
    def trigger_protective_stop(self) -> None:
        self._call("trigger_protective_stop")

    def trigger_emergency_stop(self) -> None:
        self._call("trigger_emergency_stop")

    def release_emergency_stop(self, power_on: bool = True) -> None:
        self._call("release_emergency_stop", power_on=power_on)

    def drop_connections(self, refuse_reconnect: bool = True, dashboard: bool = True) -> int:
        """See ``ControllerCore.drop_connections``: RTDE + dashboard dropped, reconnects refused."""
        return int(self._call("drop_connections", refuse_reconnect=refuse_reconnect, dashboard=dashboard))

    def allow_connections(self) -> None:
        self._call("allow_connections")

    # -- queries ----------------------------------------------------------------------------
    def state(self) -> dict:
        return self._call("state")

    def is_program_running(self) -> bool:
        return bool(self.state()["program_running"])

    def is_protective_stopped(self) -> bool:
        return bool(self.state()["protective_stopped"])

    def is_emergency_stopped(self) -> bool:
        return bool(self.state()["emergency_stopped"])

    def digital_output(self, index: int) -> bool:
        return bool(self.state()["digital_output_bits"] & (1 << index))

    def tcp_pose(self) -> np.ndarray:
        """The arm's TCP pose as the controller reports it (what RTDE streams)."""
        return np.asarray(self.state()["tcp_pose"], dtype=float)

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.state()["joint_positions"], dtype=float)

    def recipes(self) -> list[dict]:
        if self._core is not None:
            return self._core.recipes
        return self._remote.call("recipes")

    def uploaded_scripts(self) -> list[tuple[str, str]]:
        if self._core is not None:
            return list(self._core.scripts)
        return [tuple(s) for s in self._remote.call("scripts")]

    def observe(self) -> dict:
        """The simulated arm's observation: {"rgb": {"camera0": uint8[H,W,3]}, "proprio": float32[7]}
        (an arm object or task=... with a sim env)."""
        if self.arm is not None:
            return self.arm.observe()
        if self._core is not None:
            return self._core.arm.observe()
        return self._remote.call("observe")

    def gripper_width(self) -> float:
        if self.arm is not None:
            return float(self.arm.gripper_width())
        if self._core is not None:
            return float(self._core.arm.gripper_width())
        return float(self._remote.call("gripper_width"))

    def cpu_seconds(self) -> float:
        """CPU time (user+system) used by the controller's process so far."""
        if self._core is not None:
            return time.process_time()
        return float(self._remote.call("cpu")["process_time"])

    @property
    def pid(self) -> int:
        return os.getpid() if self._core is not None else self._remote.pid

    def wait_until(self, predicate: Callable[[], bool], timeout: float, poll: float = 0.01) -> bool:
        return poll_until(predicate, timeout, poll)

    def wait_for_event(self, kinds, timeout: float, since: float | None = None) -> Event | None:
        return self.events.wait_for(kinds, timeout, since)
