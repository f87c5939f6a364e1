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

import functools
import struct
from collections.abc import Sequence

import numpy as np

from schemas.errors import DecodeError

__all__ = [
    "IMU_TYPE",
    "WHEEL_STATE_TYPE",
    "imu_linear_acceleration",
    "imu_linear_accelerations",
    "wheel_state_values",
    "wheel_states_values",
]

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


_LITTLE_ENDIAN = 0x0100  # the encapsulation bytes 00 01 read as a little-endian uint16


def _uniform_batch(datas: Sequence[bytes], body_format: str, body_offset: int) -> np.ndarray | None:
    """The records of little-endian CDR messages of one length whose frame_ids are of one length, read in one pass
    (a structured view: the encapsulation, ``sec``, ``nanosec``, the frame_id's length and ``body`` of
    ``body_format`` at ``body_offset`` bytes), or None when they are not such a batch. The caller has read the
    first message's frame_id length and checked it against the type's size; the view checks the others'."""
    size = len(datas[0])
    if size < 16 or any(len(d) != size for d in datas):
        return None
    records = np.frombuffer(b"".join(datas), dtype=_record_dtype(size, body_format, body_offset))
    if (records["enc"] != _LITTLE_ENDIAN).any() or (records["length"] != records["length"][0]).any():
        return None
    return records


@functools.lru_cache(maxsize=64)
def _record_dtype(size: int, body_format: str, body_offset: int) -> np.dtype:
    """A message's header fields and ``body`` as one structured record of ``size`` bytes (made once per layout)."""
    return np.dtype(
        {
            "names": ["enc", "sec", "nanosec", "length", "body"],
            "formats": ["<u2", "<i4", "<u4", "<u4", body_format],
            "offsets": [0, 4, 8, 12, body_offset],
            "itemsize": size,
        }
    )


def _stamps_ns(records: np.ndarray) -> np.ndarray:
    return records["sec"].astype(np.int64) * 1_000_000_000 + records["nanosec"]


def _first_frame_id_length(datas: Sequence[bytes]) -> int | None:
    data = datas[0]
    if len(data) < 16 or data[:2] != b"\x00\x01":
        return None
    return _STRUCTS[b"\x00\x01"][0].unpack_from(data, 4)[2]


def imu_linear_accelerations(datas: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`imu_linear_acceleration` of many ``sensor_msgs/Imu`` at once: (n,) int64 stamps ns and (n, 3)
    float64 accelerations (m/s²), the same values. A wheel's driver sends every message alike (one frame_id, little
    endian), so a batch is one structured view of the joined bytes (450 messages: 0.12 us a message against 0.70
    for each alone).

    Returns None when the messages are not alike (lengths, frame_id lengths or byte orders differ), or not Imus:
    read each with :func:`imu_linear_acceleration` then, which says what is wrong with which.
    """
    length = _first_frame_id_length(datas) if datas else None
    if not length:
        return None
    doubles = 4 + ((12 + length + 7) & ~7)
    if len(datas[0]) < doubles + _SIZE_AFTER:
        return None
    records = _uniform_batch(datas, "(3,)<f8", doubles + 8 * _DOUBLES_BEFORE)
    if records is None:
        return None
    return _stamps_ns(records), records["body"].astype(np.float64)


def wheel_states_values(datas: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`wheel_state_values` of many ``rover_msgs/WheelState`` at once: (n,) int64 stamps ns, (n,) sinkage m
    and (n,) speed m/s (float32s widened), the same values; None when they are not alike (as
    :func:`imu_linear_accelerations`)."""
    length = _first_frame_id_length(datas) if datas else None
    if not length:
        return None
    floats = 4 + ((12 + length + 3) & ~3)
    if len(datas[0]) < floats + 8:
        return None
    records = _uniform_batch(datas, "(2,)<f4", floats)
    if records is None:
        return None
    values = records["body"].astype(np.float64)
    return _stamps_ns(records), values[:, 0], values[:, 1]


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
