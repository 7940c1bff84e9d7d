"""RTDE wire format (controller side): message framing, variable types, recipes.

Contract: pure functions and small objects, no sockets, no clock. Every
RTDE message is ``uint16 size (header included) | uint8 type | payload``,
big-endian. The variable names and their types are those of UR's RTDE guide
(Real-Time Data Exchange guide, "RTDE interface" tables); a name not listed
answers ``NOT_FOUND`` (outputs) as a real controller does, which ur_rtde
turns into an error naming the variable.
"""

from __future__ import annotations

import re
import struct
from typing import Iterator

__all__ = ["MessageType", "Recipe", "MessageReader", "frame", "variable_type", "PROTOCOL_VERSIONS"]


class MessageType:
    REQUEST_PROTOCOL_VERSION = 86  # 'V'
    GET_URCONTROL_VERSION = 118  # 'v'
    TEXT_MESSAGE = 77  # 'M'
    DATA_PACKAGE = 85  # 'U'
    SETUP_OUTPUTS = 79  # 'O'
    SETUP_INPUTS = 73  # 'I'
    START = 83  # 'S'
    PAUSE = 80  # 'P'


PROTOCOL_VERSIONS = (1, 2)
_HEADER = struct.Struct(">HB")
MAX_MESSAGE = 4096  # larger than any recipe the guide's variables can make

# struct codes of the guide's types
_CODES = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
          "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}
_WIDTH = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

_OUTPUTS = {
    "timestamp": "DOUBLE", "target_q": "VECTOR6D", "target_qd": "VECTOR6D", "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D", "target_moment": "VECTOR6D", "actual_q": "VECTOR6D", "actual_qd": "VECTOR6D",
    "actual_qdd": "VECTOR6D", "actual_current": "VECTOR6D", "actual_current_window": "VECTOR6D",
    "actual_current_as_torque": "VECTOR6D", "actual_moment": "VECTOR6D", "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D", "actual_TCP_speed": "VECTOR6D", "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D", "target_TCP_speed": "VECTOR6D", "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D", "actual_execution_time": "DOUBLE", "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE", "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE", "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE", "actual_joint_voltage": "VECTOR6D", "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32", "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32", "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE", "standard_analog_input1": "DOUBLE", "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE", "io_current": "DOUBLE", "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32", "tool_analog_input0": "DOUBLE", "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32", "tool_output_current": "DOUBLE", "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE", "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32", "ft_raw_wrench": "VECTOR6D",
    "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": "VECTOR6D", "script_control_line": "UINT32",
}
_INPUTS = {
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE", "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8", "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8", "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
# General purpose registers: (prefix, type, first index, last index)
_REGISTERS = (("int_register_", "INT32", 0, 47), ("double_register_", "DOUBLE", 0, 47),
              ("bit_register_", "BOOL", 64, 127))
_REGISTER_RE = re.compile(r"^(input|output)_(int_register_|double_register_|bit_register_)(\d+)$")


def variable_type(name: str, direction: str) -> str:
    """The guide's type of ``name`` as an ``output`` (controller -> client)
    or ``input`` (client -> controller) variable; ``NOT_FOUND`` otherwise.
    Input registers can be read as outputs too (the guide lists both)."""
    m = _REGISTER_RE.match(name)
    if m:
        kind, prefix, index = m.group(1), m.group(2), int(m.group(3))
        if direction == "input" and kind != "input":
            return "NOT_FOUND"
        for p, typ, lo, hi in _REGISTERS:
            if p == prefix and lo <= index <= hi:
                return typ
        return "NOT_FOUND"
    table = _OUTPUTS if direction == "output" else _INPUTS
    return table.get(name, "NOT_FOUND")


class Recipe:
    """One output or input recipe: names, their types and the packer."""

    def __init__(self, recipe_id: int, names: list[str], direction: str, frequency: float = 0.0) -> None:
        self.id = recipe_id
        self.names = names
        self.types = [variable_type(n, direction) for n in names]
        self.frequency = frequency
        self.valid = "NOT_FOUND" not in self.types
        self._struct = struct.Struct(">B" + "".join(_CODES[t] for t in self.types)) if self.valid else None
        self._widths = [_WIDTH.get(t, 1) for t in self.types]

    def reply(self) -> bytes:
        """The setup answer: recipe id, then the types, comma separated."""
        return bytes([self.id if self.valid else 0]) + ",".join(self.types).encode()

    def pack(self, values: dict) -> bytes:
        """A data package payload (recipe id first) from ``values``; a name
        without a value is sent as zero (the emulator does not model it)."""
        flat: list = [self.id]
        for name, width in zip(self.names, self._widths):
            v = values.get(name, 0)
            if width == 1:
                flat.append(v)
            else:
                flat.extend((v,) * width if isinstance(v, (int, float)) else v)
        return self._struct.pack(*flat)

    def unpack(self, payload: bytes) -> dict:
        """An input data package's payload (recipe id first) as a dict."""
        flat = self._struct.unpack(payload)[1:]
        out, i = {}, 0
        for name, width in zip(self.names, self._widths):
            out[name] = flat[i] if width == 1 else tuple(flat[i:i + width])
            i += width
        return out

    @property
    def size(self) -> int:
        return self._struct.size if self._struct else 0


def frame(msg_type: int, payload: bytes = b"") -> bytes:
    """One RTDE message."""
    return _HEADER.pack(_HEADER.size + len(payload), msg_type) + payload


class MessageReader:
    """Splits a byte stream into ``(type, payload)`` messages."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> Iterator[tuple[int, bytes]]:
        self._buf += data
        while len(self._buf) >= _HEADER.size:
            size, msg_type = _HEADER.unpack_from(self._buf)
            if size < _HEADER.size or size > MAX_MESSAGE:
                raise ValueError("RTDE message of size %d (limits %d..%d)" % (size, _HEADER.size, MAX_MESSAGE))
            if len(self._buf) < size:
                return
            payload = bytes(self._buf[_HEADER.size:size])
            del self._buf[:size]
            yield msg_type, payload
