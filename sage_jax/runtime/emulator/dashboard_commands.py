"""Dashboard server commands (port 29999): the replies of a UR controller, given its state.

The strings ur_rtde checks exactly: ``play`` → "Starting program", ``stop`` → "Stopped",
``pause`` → "Pausing program", ``unlock protective stop`` → "Protective stop releasing",
``load X`` → "Loading program: X"; ``get serial number`` must be numeric and ``PolyscopeVersion``
must contain four dotted numbers. Unknown lines get "could not understand: '<line>'".
"""

from __future__ import annotations

import time

from sage_jax.runtime.emulator import states as st


def polyscope_version(core) -> str:
    major, minor, bugfix, build = core.version
    return f"URSoftware {major}.{minor}.{bugfix}.{build} (Jan 01 2024)"


def reply(core, line: str) -> tuple[str, bool]:
    """(reply line, close connection after it) for one dashboard command."""
    cmd = line.strip()
    low = cmd.lower()
    with core._lock:
        prog = core.program_name or "<unnamed>"
        if low == "polyscopeversion":
            return polyscope_version(core), False
        if low == "version":
            return f"Version information: {'.'.join(map(str, core.version))}", False
        if low == "get serial number":
            return core.serial_number, False
        if low == "get robot model":
            return core.robot_model, False
        if low == "is in remote control":
            return ("true" if core.remote_control else "false"), False
        if low == "robotmode":
            return f"Robotmode: {st.ROBOT_MODE_NAMES.get(core.robot_mode, 'UNKNOWN')}", False
        if low == "safetymode":
            return f"Safetymode: {st.SAFETY_MODE_NAMES.get(core.safety_mode, 'UNDEFINED_SAFETY_MODE')}", False
        if low == "safetystatus":
            return f"Safetystatus: {st.SAFETY_MODE_NAMES.get(core.safety_mode, 'UNDEFINED_SAFETY_MODE')}", False
        if low == "programstate":
            return f"{st.RUNTIME_NAMES.get(core.runtime_state, 'STOPPED')} {prog}", False
        if low == "running":
            return f"Program running: {'true' if core.runtime_state == st.RUNTIME_PLAYING else 'false'}", False
        if low == "get loaded program":
            return (f"Loaded program: {prog}" if core.program_name else "No program loaded"), False
        if low.startswith("load "):
            core.program_name = cmd[5:].strip()
            return f"Loading program: {core.program_name}", False
        if low == "isprogramsaved":
            return f"true {prog}", False
        if low == "play":
            if core._cannot_run_reason():
                return "Failed to execute: play", False
            if core.runtime_state == st.RUNTIME_PAUSED and core.program is not None:
                core.runtime_state = st.RUNTIME_PLAYING
                core.events.add("program_resumed", name=core.program_name)
                return "Starting program", False
            if core.runtime_state == st.RUNTIME_STOPPED and core.control_script_text is not None:
                text = core.control_script_text
            else:
                return ("Starting program" if core.runtime_state == st.RUNTIME_PLAYING else "Failed to execute: play"), False
        elif low == "stop":
            core._stop_program("dashboard stop")
            return "Stopped", False
        elif low == "pause":
            if core.runtime_state == st.RUNTIME_PLAYING:
                core.runtime_state = st.RUNTIME_PAUSED
                if core.program is not None:
                    core.program.halt_motion()
                core.arm_stop()
                return "Pausing program", False
            return "Failed to execute: pause", False
        elif low == "power on":
            if core.safety_status_bits & (st.BIT_EMERGENCY_STOPPED | st.BIT_ROBOT_EMERGENCY_STOPPED):
                return "Failed to execute: power on (emergency stop active)", False
            if core.robot_mode < st.ROBOT_MODE_IDLE:
                core.robot_mode = st.ROBOT_MODE_IDLE
            return "Powering on", False
        elif low == "power off":
            core._stop_program("power off")
            core.robot_mode = st.ROBOT_MODE_POWER_OFF
            return "Powering off", False
        elif low == "brake release":
            if core.robot_mode >= st.ROBOT_MODE_IDLE:
                core.robot_mode = st.ROBOT_MODE_RUNNING
            return "Brake releasing", False
        elif low == "unlock protective stop":
            if core._protective_since is not None and time.monotonic() - core._protective_since < core.unlock_delay_s:
                return (
                    "Cannot unlock protective stop until 5s after occurrence. "
                    "Always inspect cause of protective stop before unlocking"
                ), False
            core._clear_protective_stop()
            return "Protective stop releasing", False
        elif low == "close safety popup":
            return "closing safety popup", False
        elif low == "restart safety":
            if not core.safety_status_bits & (st.BIT_EMERGENCY_STOPPED | st.BIT_ROBOT_EMERGENCY_STOPPED):
                core._clear_protective_stop()
                core._stop_program("restart safety")
                core.robot_mode = st.ROBOT_MODE_POWER_OFF
            return "Restarting safety", False
        elif low == "close popup":
            return "closing popup", False
        elif low.startswith("popup "):
            return "showing popup", False
        elif low.startswith("addtolog "):
            return "Added log message", False
        elif low.startswith("setuserrole "):
            return f"Setting user role: {cmd[12:].strip()}", False
        elif low == "getuserrole":
            return "PROGRAMMER", False
        elif low == "get operational mode":
            return "NONE", False
        elif low.startswith("set operational mode "):
            return f"Operational mode '{cmd[21:].strip()}' is set", False
        elif low == "clear operational mode":
            return "No longer controlling the operational mode. Current operational mode: 'NONE'.", False
        elif low == "shutdown":
            return "Shutting down", False
        elif low == "quit":
            return "Disconnected", True
        else:
            return f"could not understand: '{cmd}'", False
    # "play" of a stopped control program: start it again outside the dashboard branch
    core.on_program("rtde_control", text)
    return "Starting program", False
