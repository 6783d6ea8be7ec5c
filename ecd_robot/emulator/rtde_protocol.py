"""UR's RTDE protocol (version 2), as the controller speaks it on port 30004.

A package is a big-endian header, `uint16 size` (header included) and `uint8 type`, then its
payload. The controller answers each of a client's control packages with one of the same type:

- 'V' protocol version request (uint16) -> uint8 accepted;
- 'v' controller version -> uint32 major, minor, bugfix, build;
- 'O' output recipe setup (v2: double frequency, then comma-separated names) -> uint8 recipe
  id and the comma-separated types, NOT_FOUND for a name the controller does not know;
- 'I' input recipe setup (names) -> uint8 recipe id and types, IN_USE for a field another
  client's recipe already writes, NOT_FOUND for an unknown one;
- 'S' start / 'P' pause -> uint8 accepted;
- 'U' data package: the controller streams output recipes at their frequency; a client sends
  input recipes, whose values the controller applies;
- 'M' text message (v2: uint8 length + message, uint8 length + source, uint8 warning level).

The variable names and types are those of UR's RTDE guide for e-Series software 5.x.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEADER = struct.Struct(">HB")
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")
CONTROL_TYPES = {
    REQUEST_PROTOCOL_VERSION, GET_URCONTROL_VERSION, TEXT_MESSAGE, DATA_PACKAGE,
    SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE,
}  # fmt: skip
PROTOCOL_VERSION = 2
MAX_FREQUENCY_HZ = 500.0  # e-Series
MAX_PACKAGE = 4096  # the largest package the emulator reads; a bigger size field is refused

# struct formats of the RTDE types (big-endian)
TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"


def _names(text: str) -> tuple[str, ...]:
    return tuple(text.split())


def _registers(prefix: str, kind: str, first: int, last: int) -> dict[str, str]:
    return {f"{prefix}_{i}": kind for i in range(first, last + 1)}


_VECTOR6D = _names(
    "target_q target_qd target_qdd target_current target_moment actual_q actual_qd "
    "actual_current joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force "
    "target_TCP_pose target_TCP_speed joint_temperatures actual_joint_voltage payload_inertia "
    "ft_raw_wrench"
)
_DOUBLE = _names(
    "timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum "
    "actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0 "
    "standard_analog_input1 standard_analog_output0 standard_analog_output1 io_current "
    "euromap67_24V_voltage euromap67_24V_current tool_analog_input0 tool_analog_input1 "
    "tool_output_current tool_temperature tcp_force_scalar payload "
    "joint_position_deviation_ratio collision_detection_ratio"
)
_UINT32 = _names(
    "runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits "
    "euromap67_output_bits tool_mode tool_analog_input_types output_bit_registers0_to_31 "
    "output_bit_registers32_to_63 input_bit_registers0_to_31 input_bit_registers32_to_63 "
    "script_control_line"
)

OUTPUT_TYPES: dict[str, str] = {
    **dict.fromkeys(_VECTOR6D, "VECTOR6D"),
    **dict.fromkeys(_DOUBLE, "DOUBLE"),
    **dict.fromkeys(_UINT32, "UINT32"),
    "actual_digital_input_bits": "UINT64",
    "actual_digital_output_bits": "UINT64",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "tool_output_voltage": "INT32",
    "joint_mode": "VECTOR6INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "payload_cog": "VECTOR3D",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    **_registers("output_bit_register", "BOOL", 64, 127),
    **_registers("output_int_register", "INT32", 0, 47),
    **_registers("output_double_register", "DOUBLE", 0, 47),
    **_registers("input_bit_register", "BOOL", 64, 127),
    **_registers("input_int_register", "INT32", 0, 47),
    **_registers("input_double_register", "DOUBLE", 0, 47),
}

INPUT_TYPES: dict[str, str] = {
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
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
    **_registers("input_bit_register", "BOOL", 64, 127),
    **_registers("input_int_register", "INT32", 0, 47),
    **_registers("input_double_register", "DOUBLE", 0, 47),
}


class ProtocolError(Exception):
    """A package the controller cannot accept: the connection is closed."""


def package(kind: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def text_message(message: str, source: str = "ecd emulator", level: int = 0) -> bytes:
    """A v2 'M' package (level: 0 exception, 1 error, 2 warning, 3 info)."""
    m, s = message.encode()[:255], source.encode()[:255]
    return package(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


@dataclass(frozen=True)
class Recipe:
    """A set-up output or input recipe: its id, names and their struct."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    frequency: float = 0.0  # outputs only

    @property
    def valid(self) -> bool:
        return all(t in TYPE_FORMATS for t in self.types)

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in self.types))

    def pack(self, values: dict[str, object]) -> bytes:
        flat: list[object] = [self.recipe_id]
        for name, kind in zip(self.names, self.types, strict=True):
            value = values[name]
            if kind.startswith("VECTOR"):
                flat.extend(value)  # type: ignore[arg-type]
            else:
                flat.append(value)
        return package(DATA_PACKAGE, self.struct.pack(*flat))

    def unpack(self, payload: bytes) -> dict[str, object]:
        """The values of a client's data package for this (input) recipe."""
        try:
            flat = list(self.struct.unpack(payload))
        except struct.error as exc:
            raise ProtocolError(
                f"data package of {len(payload)} bytes for recipe {self.recipe_id}, which "
                f"has {self.struct.size}"
            ) from exc
        flat.pop(0)
        out: dict[str, object] = {}
        for name, kind in zip(self.names, self.types, strict=True):
            n = int(TYPE_FORMATS[kind][0]) if kind.startswith("VECTOR") else 1
            out[name] = tuple(flat[:n]) if n > 1 else flat[0]
            del flat[:n]
        return out


def split_names(payload: bytes) -> tuple[str, ...]:
    try:
        text = payload.decode("ascii")
    except UnicodeDecodeError as exc:
        raise ProtocolError("variable names are not ASCII") from exc
    return tuple(name.strip() for name in text.split(",") if name.strip())
