"""RTDE wire format (protocol version 2): package framing, the field type table, typed packing.

Framing: big-endian ``uint16 size`` (including the 3-byte header) + ``uint8 type`` + payload.
The ur_rtde client decodes data packages with its own built-in type table, so every field must be
served with exactly the official type listed here (the table mirrors the one in UR's RTDE guide).
"""

from __future__ import annotations

import struct

# Package types.
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

HEADER = struct.Struct(">HB")

# struct code and number of scalars of each RTDE type.
TYPE_CODES = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}

# Inputs a client may write (besides the input registers below).
_INPUT_FIELDS = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "external_force_torque": "VECTOR6D",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
}

_OUTPUT_FIELDS = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "actual_current_as_torque": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "tcp_offset": "VECTOR6D",
    "actual_TCP_acceleration": "VECTOR6D",
    "target_TCP_acceleration": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "actual_configurable_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "target_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "actual_configurable_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "actual_robot_energy_consumed": "DOUBLE",
    "actual_robot_braking_energy_dissipated": "DOUBLE",
    "encoder0_raw": "INT32",
    "encoder1_raw": "INT32",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "ft_raw_wrench": "VECTOR6D",
    "wrench_calc_from_currents": "VECTOR6D",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "time_scale_source": "INT32",
    "target_gravity": "VECTOR3D",
    "target_base_acceleration": "VECTOR6D",
    "control_step": "UINT64",
    "target_base_wrench": "VECTOR6D",
}

NUM_REGISTERS = 48  # int and double registers 0..47 (24..47 are the "upper range")


def _build_table() -> dict[str, str]:
    table = dict(_INPUT_FIELDS)
    table.update(_OUTPUT_FIELDS)
    for i in range(NUM_REGISTERS):
        for side in ("input", "output"):
            table[f"{side}_int_register_{i}"] = "INT32"
            table[f"{side}_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        table[f"input_bit_register_{i}"] = "BOOL"
        table[f"output_bit_register_{i}"] = "BOOL"
    return table


FIELD_TYPES: dict[str, str] = _build_table()
# Names a client may use in an input recipe (SETUP_INPUTS).
INPUT_NAMES = frozenset(
    set(_INPUT_FIELDS)
    | {n for n in FIELD_TYPES if n.startswith(("input_int_register_", "input_double_register_", "input_bit_register_"))}
)


def frame(package_type: int, payload: bytes = b"") -> bytes:
    """One RTDE package: header + payload."""
    return HEADER.pack(HEADER.size + len(payload), package_type) + payload


def split_names(payload: bytes) -> list[str]:
    """Comma-separated variable names; empty names (ur_rtde sends a trailing comma) are dropped."""
    return [n.strip() for n in payload.decode("ascii", errors="replace").split(",") if n.strip()]


class Recipe:
    """A registered recipe: ordered names, their types, and a struct for the values."""

    def __init__(self, recipe_id: int, names: list[str], types: list[str]):
        self.id = recipe_id
        self.names = names
        self.types = types
        self.struct = struct.Struct(">B" + "".join(TYPE_CODES[t][0] for t in types))
        self._widths = [TYPE_CODES[t][1] for t in types]

    def pack(self, values: list) -> bytes:
        """values: one entry per field (scalars, or sequences for vectors), in recipe order."""
        flat = [self.id]
        for v, w in zip(values, self._widths):
            if w == 1:
                flat.append(v)
            else:
                flat.extend(v)
        return frame(DATA_PACKAGE, self.struct.pack(*flat))

    def unpack(self, payload: bytes) -> dict:
        """Payload of a client data package (recipe id byte included) → {name: value}."""
        flat = self.struct.unpack(payload)
        out = {}
        i = 1
        for name, w in zip(self.names, self._widths):
            if w == 1:
                out[name] = flat[i]
            else:
                out[name] = tuple(flat[i : i + w])
            i += w
        return out


def text_message(message: str, source: str = "emulator", level: int = 3) -> bytes:
    """A protocol-v2 text message package (level 0 exception … 3 info)."""
    m = message.encode()[:255]
    s = source.encode()[:255]
    return frame(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))
