"""The session gate: a pinned run takes its own session only; an open one a new session only after quiet."""

from __future__ import annotations

import pytest

from schemas import topics as T
from services.runtime.node import Envelope, Node, collect
from services.runtime.sessions import SessionGate, Verdict, parse_session


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_a_pinned_gate_takes_its_session_only_and_counts_the_rest():
    gate = SessionGate(0xABC)
    assert gate.judge(T.FEATURES, 0xABC) is Verdict.TAKE
    assert [gate.judge(T.FEATURES, s) for s in (0x123, 0, 0x124)] == [Verdict.REFUSE] * 3
    assert gate.judge(T.DIAGNOSTICS, 0) is Verdict.TAKE  # every service's health belongs to no session
    assert gate.refused == 3
    assert not gate.admits(T.ODOM, 0x123) and gate.admits(T.ODOM, 0xABC) and gate.admits(T.DIAGNOSTICS, 7)


def test_an_open_gate_takes_a_new_session_only_once_the_current_one_is_quiet():
    clock = _Clock()
    gate = SessionGate(quiet_s=2.0, clock=clock)
    assert gate.judge(T.ODOM, 1) is Verdict.TAKE  # the first session: nothing to forget
    clock.t = 1.0
    assert gate.judge(T.ODOM, 2) is Verdict.REFUSE  # while 1 streams, 2 is an intruder, however often it comes
    clock.t = 1.5
    assert gate.judge(T.ODOM, 1) is Verdict.TAKE
    clock.t = 3.4
    assert gate.judge(T.ODOM, 2) is Verdict.REFUSE  # 1.9 s of quiet
    clock.t = 3.6
    assert gate.judge(T.ODOM, 2) is Verdict.NEW  # 2.1 s: a new source (a camera restarted)
    assert gate.judge(T.ODOM, 1) is Verdict.REFUSE
    assert gate.judge(T.ODOM, 0) is Verdict.TAKE  # a sender naming no session belongs to what runs
    assert gate.refused == 3


class _Forgetful(Node):
    name = "probe"
    inputs = (T.ODOM,)

    def __init__(self) -> None:
        super().__init__()
        self.resets = 0
        self.handled: list[int] = []

    def new_source(self) -> None:
        self.resets += 1

    def handle(self, env):
        self.handled.append(env.source)
        return []


def _odom(source: int) -> Envelope:
    return Envelope(T.ODOM, T.TOPIC_TYPES[T.ODOM], 1, 0.0, b"", source=source)


def test_a_flood_of_another_session_never_resets_a_node_and_is_counted():
    node = _Forgetful()
    collect(node, [_odom(5), *(_odom(900 + i) for i in range(1000)), _odom(5)])
    assert node.resets == 0
    assert node.handled == [5, 5]
    assert node.stats.bad == 1000 and node.stats.reasons["bad.foreign_session"] == 1000
    assert "while the current one (00000005) streams" in node.stats.last_error


def test_a_pinned_node_refuses_the_unnamed_too():
    node = _Forgetful()
    node.gate = SessionGate(5)
    collect(node, [_odom(0), _odom(6), _odom(5)])
    assert node.handled == [5] and node.stats.reasons["bad.foreign_session"] == 2
    assert "is not this run's (00000005)" in node.stats.last_error


@pytest.mark.parametrize(("text", "value"), [("1f2e3d4c", 0x1F2E3D4C), ("0x10", 16)])
def test_parse_session(text, value):
    assert parse_session(text) == value


@pytest.mark.parametrize("text", ["", "xyz", "0", "100000000"])
def test_parse_session_refuses(text):
    with pytest.raises(ValueError, match="--session"):
        parse_session(text)
