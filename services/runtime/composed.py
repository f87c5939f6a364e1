"""Several stages in one process, as a ROS 2 component container hosts several nodes: one zenoh session, and what
one hosted stage sends another goes to it as a call, not through the bus.

Each stage behind zenoh is a process of its own, which on a two-core machine costs more than the messages
themselves: a process's wakeups, its own copy and decode of every message it takes, and the caches it shares with
ten others (``terrain bench --e2e`` prints run A's services as calls in one process beside run A). A
:class:`ComposedNode` serves its stages from one loop: a message from the bus goes to every hosted stage that takes
its topic (each through :func:`~services.runtime.node.run`, as a served stage: its own session gate, clock,
counters and errors); what a hosted stage sends goes to the hosted stages that take it, in order, as the same
envelope (decoded once for all of them: :meth:`~services.runtime.node.Envelope.parsed`), and onto the bus for
everyone else. The hosted stages' health goes out under their own names, so the lockstep source and the viewer see
the same stages as before, beside the process's own (its name ``a+b+...``: what a supervisor waits for).

A stage fed through zenoh's channels (the learner's wheels: :attr:`~services.runtime.node.Node.sampled_topics`)
is not hosted.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Sequence

from services.runtime.node import Envelope, Node, run
from services.runtime.sessions import SessionGate

__all__ = ["ComposedNode"]


class ComposedNode(Node):
    """The stages ``nodes`` served as one (module docstring).

    Parameters
    ----------
    nodes : sequence of Node
        The hosted stages, none with sampled topics, no two of the same name.

    Raises
    ------
    ValueError
        For no stage, a stage with sampled topics, or two of one name.
    """

    def __init__(self, nodes: Sequence[Node]) -> None:
        super().__init__()
        if not nodes:
            raise ValueError("a composition needs at least one stage")
        if sampled := [n.name for n in nodes if n.sampled_topics]:
            raise ValueError(f"{', '.join(sampled)}: fed through zenoh's channels, cannot be hosted")
        names = [n.name for n in nodes]
        if len(set(names)) != len(names):
            raise ValueError(f"two stages of one name in {names}")
        self.nodes = tuple(nodes)
        self.name = "+".join(names)
        made = {t for n in nodes for t in (*n.outputs, *n.optional_outputs)}
        self.internal = frozenset(t for n in nodes for t in n.inputs if t in made)
        # a topic a hosted stage sends never comes back from the bus: it goes to its hosted takers as a call
        self.inputs = tuple(dict.fromkeys(t for n in nodes for t in n.inputs if t not in made))
        self.outputs = tuple(dict.fromkeys(t for n in nodes for t in n.outputs))
        self.optional_outputs = tuple(dict.fromkeys(t for n in nodes for t in n.optional_outputs))
        self.unclocked_topics = frozenset(t for n in nodes for t in n.unclocked_topics)
        self.drains_on_stop = any(n.drains_on_stop for n in nodes)
        self.takers: dict[str, tuple[Node, ...]] = {
            t: tuple(n for n in nodes if t in n.inputs) for t in {*self.inputs, *self.internal}
        }

    # the bus sets these on the node it serves: each hosted stage gets its own (a session gate tracks one stage's
    # session: shared, the first stage's switch would hide the new session from the others)
    @property
    def listened(self) -> Callable[[str], bool]:
        return self._listened

    @listened.setter
    def listened(self, listened: Callable[[str], bool]) -> None:
        self._listened = listened
        for n in getattr(self, "nodes", ()):
            n.listened = lambda topic, outside=listened: topic in self.internal or outside(topic)

    @property
    def gate(self) -> SessionGate:
        return self._gate

    @gate.setter
    def gate(self, gate: SessionGate) -> None:
        self._gate = gate
        for n in getattr(self, "nodes", ()):
            n.gate = SessionGate(gate.pinned, quiet_s=gate.quiet_s, clock=gate.clock)

    def admit(self, env: Envelope) -> bool:
        """Every hosted stage judges the message's session itself (:func:`~services.runtime.node.run`); another
        session than a pinned run's is refused here, before any of them, and counted on the process's health."""
        return self._gate.admits(env.topic, env.source) or super().admit(env)

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """``env`` to every hosted stage that takes it, what they send to those that take that, and so on; every
        envelope they send that someone outside listens to (a hosted stage's input only when someone does)."""
        return self._spread(env, ())

    def idle(self) -> Iterable[Envelope]:
        """Each hosted stage's idle turn, what it sends handed on as :meth:`handle` hands it."""
        return self._spread(None, self.nodes)

    def _spread(self, env: Envelope | None, idle: Sequence[Node]) -> list[Envelope]:
        """``env`` (from the bus) and the idle turns of ``idle`` through the hosted stages, breadth first: what each
        sends goes to its hosted takers in the order it was sent."""
        sent: list[Envelope] = []
        waiting: deque[Envelope] = deque()

        def give(e: Envelope) -> None:
            for n in self.takers.get(e.topic, ()):
                run(n, [e], waiting.append)

        for n in idle:
            run(n, [None], waiting.append)
        if env is not None:
            give(env)
        while waiting:
            e = waiting.popleft()
            if e.topic not in self.internal or self._listened(e.topic):
                sent.append(e)
            give(e)
        return sent

    def warm_up(self) -> None:
        """Each hosted stage's warm-up, in turn."""
        for n in self.nodes:
            n.warm_up()

    def health(self, wall_ns: int | None = None) -> list[Envelope]:
        """The process's own health (its name: what a supervisor waits for; the messages it took and sent, its queue's
        drops), then each hosted stage's under the stage's name."""
        return [self.diagnostics(wall_ns), *(n.diagnostics(wall_ns) for n in self.nodes)]
