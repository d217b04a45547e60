"""Grippers behind one small interface: ``command(width)`` and ``width()`` (metres).

* :class:`DigitalOutputGripper` -- a binary gripper on a UR digital output, driven through
  ``RTDEIOInterface`` (standard or tool DO) and read back through ``RTDEReceiveInterface``.
  The output changes only when the commanded width crosses ``threshold``, so streaming widths at
  the servo rate costs one RTDE package per open/close.
* :class:`SimGripper` -- holds the commanded width for a simulated arm that tracks it.

Other grippers (Robotiq socket, WSG-50) implement the same two methods.
"""

from __future__ import annotations

from typing import Protocol


class Gripper(Protocol):
    def command(self, width: float) -> None:
        """Ask for an opening width (m); raise RuntimeFault('command_failed') if the device refused."""

    def width(self) -> float:
        """The current (or last known) opening width (m)."""


class DigitalOutputGripper:
    """Closed when the commanded width is below ``threshold``; DO high means closed unless ``invert``."""

    def __init__(self, io, receive, *, pin: int = 0, tool: bool = False, open_width: float = 0.08,
                 closed_width: float = 0.0, threshold: float | None = None, invert: bool = False):
        if not (0 <= pin <= 7 if not tool else 0 <= pin <= 1):
            raise ValueError(f"--gripper_do: pin {pin} out of range ({'tool 0-1' if tool else 'standard 0-7'})")
        self._io = io
        self._receive = receive
        self.pin = int(pin)
        self.tool = bool(tool)
        self.open_width = float(open_width)
        self.closed_width = float(closed_width)
        self.threshold = float(threshold if threshold is not None else 0.5 * (open_width + closed_width))
        self.invert = bool(invert)
        self._closed: bool | None = None

    def command(self, width: float) -> None:
        from sage_jax.runtime.safety import RuntimeFault

        closed = float(width) < self.threshold
        if closed == self._closed:
            return
        level = closed != self.invert
        if self.tool:
            ok = self._io.setToolDigitalOut(self.pin, level)
        else:
            ok = self._io.setStandardDigitalOut(self.pin, level)
        if not ok:
            raise RuntimeFault("command_failed", f"gripper: {'setToolDigitalOut' if self.tool else 'setStandardDigitalOut'}"
                                                 f"({self.pin}, {level}) returned False")
        self._closed = closed

    def width(self) -> float:
        bit = self.pin + (16 if self.tool else 0)
        try:
            level = bool(self._receive.getDigitalOutState(bit))
        except RuntimeError:
            level = bool(self._closed) != self.invert if self._closed is not None else self.invert
        closed = level != self.invert
        return self.closed_width if closed else self.open_width


class SimGripper:
    """Commanded width, read back from the simulated arm if ``read`` is given."""

    def __init__(self, initial_width: float = 0.08, read=None):
        self.target = float(initial_width)
        self._read = read

    def command(self, width: float) -> None:
        self.target = float(width)

    def width(self) -> float:
        return float(self._read()) if self._read is not None else self.target
