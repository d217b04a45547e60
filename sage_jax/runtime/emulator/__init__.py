"""Emulated UR controller (placeholder docstring, replaced below)."""

from sage_jax.runtime.emulator.arm import Arm, KinematicArm
from sage_jax.runtime.emulator.controller import EmulatedController, parse_version
from sage_jax.runtime.emulator.events import Event, EventLog
from sage_jax.runtime.emulator.sim_arm import SimTaskArm

__all__ = ["Arm", "EmulatedController", "Event", "EventLog", "KinematicArm", "SimTaskArm", "parse_version"]
