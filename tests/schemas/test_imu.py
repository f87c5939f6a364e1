"""The Imu and WheelState fast paths agree with rosbags' decoder, little- and big-endian, for any frame_id length."""

import numpy as np
import pytest

from schemas import codec
from schemas.errors import DecodeError
from schemas.imu import (
    IMU_TYPE,
    WHEEL_STATE_TYPE,
    imu_linear_acceleration,
    imu_linear_accelerations,
    wheel_state_values,
    wheel_states_values,
)


@pytest.mark.parametrize("little_endian", [True, False])
def test_agrees_with_the_decoder_for_every_padding(little_endian):
    rng = np.random.default_rng(5)
    for length in range(13):  # every remainder of the frame_id's length modulo 8
        acc = rng.normal(size=3)
        msg = codec.make(
            IMU_TYPE,
            header=codec.header(int(rng.integers(0, 2**61 // 1000)), "w" * length),
            orientation=codec.make("geometry_msgs/msg/Quaternion", x=0.1, y=0.2, z=0.3, w=0.9),
            angular_velocity=codec.make("geometry_msgs/msg/Vector3", x=7.0, y=8.0, z=9.0),
            linear_acceleration=codec.make("geometry_msgs/msg/Vector3", x=acc[0], y=acc[1], z=acc[2]),
            linear_acceleration_covariance=rng.normal(size=9),
        )
        data = codec.TYPESTORE.serialize_cdr(msg, IMU_TYPE, little_endian=little_endian)
        back = codec.TYPESTORE.deserialize_cdr(data, IMU_TYPE)
        a = back.linear_acceleration
        assert imu_linear_acceleration(data) == (codec.stamp_ns(back.header), a.x, a.y, a.z)


def test_bytes_that_are_no_imu_are_refused():
    data = codec.encode(codec.make(IMU_TYPE, header=codec.header(5, "front_left_wheel")))
    with pytest.raises(DecodeError, match="cannot hold an Imu"):
        imu_linear_acceleration(data[:-8], topic="wheels/front_left/imu")
    with pytest.raises(DecodeError, match="not CDR"):
        imu_linear_acceleration(b"\x07\x07" + data[2:])


@pytest.mark.parametrize("little_endian", [True, False])
def test_wheel_state_agrees_with_the_decoder_for_every_padding(little_endian):
    rng = np.random.default_rng(6)
    for length in range(9):  # every remainder of the frame_id's length modulo 4, twice
        sinkage, speed = rng.uniform(0, 0.05), rng.uniform(-0.2, 0.2)
        msg = codec.make(
            WHEEL_STATE_TYPE,
            header=codec.header(int(rng.integers(0, 2**61 // 1000)), "w" * length),
            sinkage=sinkage,
            speed=speed,
        )
        data = codec.TYPESTORE.serialize_cdr(msg, WHEEL_STATE_TYPE, little_endian=little_endian)
        back = codec.TYPESTORE.deserialize_cdr(data, WHEEL_STATE_TYPE)
        assert wheel_state_values(data) == (codec.stamp_ns(back.header), float(back.sinkage), float(back.speed))
        assert wheel_state_values(data)[1] == pytest.approx(sinkage, rel=1e-6)


def test_bytes_that_are_no_wheel_state_are_refused():
    data = codec.encode(codec.make(WHEEL_STATE_TYPE, header=codec.header(5, "front_left_wheel")))
    with pytest.raises(DecodeError, match="cannot hold a WheelState"):
        wheel_state_values(data[:-4], topic="wheels/front_left/state")
    with pytest.raises(DecodeError, match="not CDR"):
        wheel_state_values(b"\x07\x07" + data[2:])


def _imus(n: int, frame_id: str, *, little_endian: bool = True, seed: int = 7) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        acc = rng.normal(size=3)
        msg = codec.make(
            IMU_TYPE,
            header=codec.header(1_700_000_000_000_000_000 + 10_000_000 * i + int(rng.integers(0, 999)), frame_id),
            linear_acceleration=codec.make("geometry_msgs/msg/Vector3", x=acc[0], y=acc[1], z=acc[2]),
        )
        out.append(codec.TYPESTORE.serialize_cdr(msg, IMU_TYPE, little_endian=little_endian))
    return out


@pytest.mark.parametrize("frame_id", ["w", "front_left_wheel_imu", "abcdefg"])
def test_a_batch_of_alike_imus_reads_as_each_alone(frame_id):
    datas = _imus(50, frame_id)
    stamps, acc = imu_linear_accelerations(datas)
    assert stamps.dtype == np.int64 and acc.shape == (50, 3)
    for data, t, a in zip(datas, stamps, acc, strict=True):
        assert imu_linear_acceleration(data) == (t, *a)
        back = codec.TYPESTORE.deserialize_cdr(data, IMU_TYPE)
        assert (codec.stamp_ns(back.header), back.linear_acceleration.z) == (t, a[2])


def test_a_batch_that_is_not_alike_is_left_to_the_one_by_one_reader():
    alike = _imus(4, "front_left")
    assert imu_linear_accelerations([*alike, *_imus(1, "rear_left_x")]) is None  # another length
    assert imu_linear_accelerations([*alike, *_imus(1, "rear_right")]) is not None  # a frame_id as long: alike
    assert imu_linear_accelerations([*alike, *_imus(1, "rear_left")]) is None  # as many bytes, another layout
    assert imu_linear_accelerations([*alike, *_imus(1, "front_left", little_endian=False)]) is None
    odd = bytearray(alike[2])
    odd[12] += 1  # a frame_id length of its own in a message of the same size
    assert imu_linear_accelerations([alike[0], bytes(odd)]) is None
    assert imu_linear_accelerations([alike[0][:-8]]) is None  # too short for an Imu
    assert imu_linear_accelerations([]) is None


def test_a_batch_of_wheel_states_reads_as_each_alone():
    rng = np.random.default_rng(8)
    datas = [
        codec.encode(
            codec.make(
                WHEEL_STATE_TYPE,
                header=codec.header(10**18 + 80_000_000 * i, "front_left_wheel"),
                sinkage=float(rng.uniform(0, 0.05)),
                speed=float(rng.uniform(-0.2, 0.2)),
            )
        )
        for i in range(30)
    ]
    stamps, sinkage, speed = wheel_states_values(datas)
    assert [wheel_state_values(d) for d in datas] == list(zip(stamps, sinkage, speed, strict=True))
    assert wheel_states_values([datas[0][:-4]]) is None
