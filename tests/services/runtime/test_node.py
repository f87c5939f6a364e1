"""Envelope: the decoded message and the records parsed from it are made once and shared."""

import pytest

from schemas import codec
from schemas.errors import DecodeError
from services.runtime.node import Envelope


def test_a_parsed_record_is_made_once_per_envelope_and_parser_and_a_failure_keeps_nothing():
    msg = codec.make("std_msgs/msg/String", data="abc")
    env = Envelope("chatter", "std_msgs/msg/String", 3, 1.0, codec.encode(msg))
    calls = []

    def length(m) -> int:
        calls.append(m.data)
        return len(m.data)

    assert env.parsed(length) == 3 and env.parsed(length) == 3 and calls == ["abc"]
    assert env.parsed(lambda m: m.data.upper()) == "ABC"  # another parser: its own record
    assert env == Envelope("chatter", "std_msgs/msg/String", 3, 1.0, env.data, env.msg)  # the cache is no field

    def refuse(m):
        raise DecodeError("no", schema="std_msgs/msg/String", field="data")

    for _ in range(2):
        with pytest.raises(DecodeError, match="no"):
            env.parsed(refuse)
