"""Server side of the Universal Robots RTDE wire protocol (protocol version 2), big-endian.

Every packet is ``uint16 size`` (header included) + ``uint8 type`` + payload.  Only what a controller needs to answer
ur_rtde is here: variable types, recipes, packet framing.
"""

from __future__ import annotations

import re
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = 86  # 'V'
GET_URCONTROL_VERSION = 118  # 'v'
TEXT_MESSAGE = 77  # 'M'
DATA_PACKAGE = 85  # 'U'
CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
CONTROL_PACKAGE_START = 83  # 'S'
CONTROL_PACKAGE_PAUSE = 80  # 'P'

NOT_FOUND = "NOT_FOUND"

TYPE_FORMATS: dict[str, str] = {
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

_VECTOR6D = (
    "target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_qdd actual_current "
    "actual_current_as_torque actual_moment joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force "
    "target_TCP_pose target_TCP_speed joint_temperatures actual_joint_voltage ft_raw_wrench payload_inertia "
    "external_force_torque actual_current_window target_q_window"
)
_DOUBLE = (
    "timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
    "actual_robot_voltage actual_robot_current standard_analog_input0 standard_analog_input1 standard_analog_output0 "
    "standard_analog_output1 io_current tool_analog_input0 tool_analog_input1 tool_output_current tool_temperature "
    "tcp_force_scalar payload joint_position_deviation_ratio collision_detection_ratio speed_slider_fraction "
    "standard_analog_output_0 standard_analog_output_1"
)
_UINT32 = (
    "runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits euromap67_output_bits "
    "tool_mode tool_analog_input_types output_bit_registers0_to_31 output_bit_registers32_to_63 "
    "input_bit_registers0_to_31 input_bit_registers32_to_63 script_control_line speed_slider_mask"
)
_UINT8 = (
    "tool_output_mode tool_digital_output0_mode tool_digital_output1_mode standard_digital_output_mask "
    "standard_digital_output configurable_digital_output_mask configurable_digital_output tool_digital_output_mask "
    "tool_digital_output standard_analog_output_mask standard_analog_output_type"
)

VARIABLE_TYPES: dict[str, str] = {
    **dict.fromkeys(_VECTOR6D.split(), "VECTOR6D"),
    **dict.fromkeys(_DOUBLE.split(), "DOUBLE"),
    **dict.fromkeys(_UINT32.split(), "UINT32"),
    **dict.fromkeys(_UINT8.split(), "UINT8"),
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
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def variable_type(name: str) -> str:
    """The RTDE type name of a variable, or ``NOT_FOUND``."""
    match = _REGISTER.match(name)
    if match:
        return _REGISTER_TYPES[match.group(2)]
    return VARIABLE_TYPES.get(name, NOT_FOUND)


@dataclass
class Recipe:
    """One output or input recipe: the variable names, their types and the packed layout."""

    recipe_id: int
    names: list[str]
    types: list[str]
    layout: struct.Struct = field(init=False)

    def __post_init__(self) -> None:
        self.layout = struct.Struct(">" + "".join(TYPE_FORMATS.get(t, "") for t in self.types))

    @property
    def valid(self) -> bool:
        return NOT_FOUND not in self.types

    def pack(self, values: dict[str, object]) -> bytes:
        """The payload of a data package: recipe id then the values in recipe order."""
        flat: list[object] = []
        for name, kind in zip(self.names, self.types, strict=True):
            value = values.get(name, 0)
            if kind.startswith("VECTOR"):
                flat.extend(value if isinstance(value, Sequence) else [0] * int(TYPE_FORMATS[kind][0]))
            else:
                flat.append(value)
        return bytes([self.recipe_id]) + self.layout.pack(*flat)

    def unpack(self, payload: bytes) -> dict[str, object]:
        """Values of a data package body (the recipe id byte already removed)."""
        flat = list(self.layout.unpack_from(payload))
        values: dict[str, object] = {}
        for name, kind in zip(self.names, self.types, strict=True):
            if kind.startswith("VECTOR"):
                count = int(TYPE_FORMATS[kind][0])
                values[name], flat = flat[:count], flat[count:]
            else:
                values[name] = flat.pop(0)
        return values


def make_recipe(recipe_id: int, names_csv: str) -> Recipe:
    names = [n.strip() for n in names_csv.split(",") if n.strip()]
    return Recipe(recipe_id, names, [variable_type(n) for n in names])


def parse_output_setup(payload: bytes) -> tuple[float, str]:
    """Frequency and variable names of a protocol-2 output setup request."""
    (frequency,) = struct.unpack_from(">d", payload)
    return frequency, payload[8:].decode("ascii", errors="replace")


def setup_reply(recipe: Recipe) -> bytes:
    return bytes([recipe.recipe_id if recipe.valid else 0]) + ",".join(recipe.types).encode("ascii")


def text_message(message: str, source: str = "loopback", level: int = 0) -> bytes:
    """A protocol-2 text message payload (server to client)."""
    msg = message.encode()[:255]
    src = source.encode()[:255]
    return bytes([len(msg)]) + msg + bytes([len(src)]) + src + bytes([level])


def controller_version_reply(major: int, minor: int, bugfix: int, build: int) -> bytes:
    return struct.pack(">IIII", major, minor, bugfix, build)


def recv_exact(sock: socket.socket, count: int) -> bytes:
    """Exactly ``count`` bytes, or raise ``ConnectionError`` when the peer closed."""
    chunks: list[bytes] = []
    remaining = count
    while remaining:
        chunk = sock.recv(remaining)
        if not chunk:
            raise ConnectionError("peer closed the connection")
        chunks.append(chunk)
        remaining -= len(chunk)
    return b"".join(chunks)


def read_packet(sock: socket.socket) -> tuple[int, bytes]:
    size, kind = HEADER.unpack(recv_exact(sock, HEADER.size))
    payload = recv_exact(sock, size - HEADER.size) if size > HEADER.size else b""
    return kind, payload


def encode_packet(kind: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload
