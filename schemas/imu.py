"""A ``sensor_msgs/Imu``'s stamp and linear acceleration, and a ``rover_msgs/WheelState``'s stamp, sinkage and speed,
read from their CDR bytes without decoding the messages.

The learn service takes every wheel leg's IMU at 100 Hz: four wheels are 400 messages a second of stream time, and
a replay runs many times faster. rosbags decodes one in ~23 µs here; the two fields it needs sit at offsets that
depend only on the ``frame_id``'s length, so they are read in ~2 µs (a test checks the two agree).

CDR [1]_ layout after the 4-byte encapsulation: ``header.stamp`` (int32 sec, uint32 nanosec), ``header.frame_id``
(uint32 length with the NUL, the bytes), padding to 8, then float64s: orientation (4), its covariance (9),
angular_velocity (3), its covariance (9), linear_acceleration (3), its covariance (9). A WheelState's two float32s
follow its frame_id, aligned to 4.

References
----------
.. [1] Object Management Group (2012). Common Object Request Broker Architecture (CORBA), version 3.3, Part 2:
   Interoperability (Common Data Representation, CDR).
"""

from __future__ import annotations

import struct

from schemas.errors import DecodeError

__all__ = ["IMU_TYPE", "WHEEL_STATE_TYPE", "imu_linear_acceleration", "wheel_state_values"]

IMU_TYPE = "sensor_msgs/msg/Imu"
WHEEL_STATE_TYPE = "rover_msgs/msg/WheelState"
_DOUBLES_BEFORE = 4 + 9 + 3 + 9  # orientation, its covariance, angular velocity, its covariance
_SIZE_AFTER = 8 * (_DOUBLES_BEFORE + 3 + 9)
# per CDR encapsulation (LE, BE): the header's (sec, nanosec, frame_id length), an Imu's linear acceleration, a
# WheelState's two floats; compiled once (a format string per call cost a third of the read)
_STRUCTS = {
    key: (struct.Struct(e + "iII"), struct.Struct(e + "3d"), struct.Struct(e + "2f"))
    for key, e in ((b"\x00\x01", "<"), (b"\x00\x00", ">"))
}


def _header(
    data: bytes | bytearray | memoryview, schema: str, topic: str
) -> tuple[tuple[struct.Struct, struct.Struct, struct.Struct], int, int]:
    """(the byte order's structs, stamp ns, frame_id length with its NUL) of a CDR message that starts with a
    Header."""
    head = data[:2]
    structs = _STRUCTS.get(head if type(head) is bytes else bytes(head))
    if structs is None or len(data) < 16:
        raise DecodeError(f"not CDR ({len(data)} bytes)", schema=schema, topic=topic)
    sec, nanosec, length = structs[0].unpack_from(data, 4)
    return structs, sec * 1_000_000_000 + nanosec, length


def imu_linear_acceleration(
    data: bytes | bytearray | memoryview, *, topic: str = ""
) -> tuple[int, float, float, float]:
    """(stamp ns, x, y, z) of a CDR-encoded ``sensor_msgs/Imu`` (m/s²).

    Raises
    ------
    DecodeError
        When the bytes are not an Imu's (unknown encapsulation, a frame_id running past the end, too short).
    """
    structs, stamp_ns, length = _header(data, IMU_TYPE, topic)
    body = 12 + length  # the stamp, the string's length and its bytes, from the start of the body
    doubles = 4 + ((body + 7) & ~7)  # aligned to 8 within the body, which starts after the encapsulation
    if length == 0 or len(data) < doubles + _SIZE_AFTER:
        raise DecodeError(
            f"{len(data)} bytes cannot hold an Imu with a {length}-byte frame_id", schema=IMU_TYPE, topic=topic
        )
    x, y, z = structs[1].unpack_from(data, doubles + 8 * _DOUBLES_BEFORE)
    return stamp_ns, x, y, z


def wheel_state_values(data: bytes | bytearray | memoryview, *, topic: str = "") -> tuple[int, float, float]:
    """(stamp ns, sinkage m, speed m/s) of a CDR-encoded ``rover_msgs/WheelState`` (float32s widened).

    Raises
    ------
    DecodeError
        When the bytes are not a WheelState's (unknown encapsulation, a frame_id running past the end, too short).
    """
    structs, stamp_ns, length = _header(data, WHEEL_STATE_TYPE, topic)
    floats = 4 + ((12 + length + 3) & ~3)  # aligned to 4 within the body
    if length == 0 or len(data) < floats + 8:
        raise DecodeError(
            f"{len(data)} bytes cannot hold a WheelState with a {length}-byte frame_id",
            schema=WHEEL_STATE_TYPE,
            topic=topic,
        )
    sinkage, speed = structs[2].unpack_from(data, floats)
    return stamp_ns, sinkage, speed
