"""The exceptions of ``schemas``: one root, :class:`SchemaError`, with subclasses naming schema, topic and field."""

from __future__ import annotations

__all__ = ["DecodeError", "EncodeError", "SchemaError", "UnknownSchemaError", "UnknownTopicError"]


def _where(schema: str | None, topic: str | None) -> str:
    if topic and schema:
        return f"{topic} as {schema}"
    return topic or schema or "message"


class SchemaError(Exception):
    """Root of every error raised by ``schemas`` (codec, image helpers, topic table)."""


class _CodecError(SchemaError):
    """A message that cannot be decoded or encoded (the two share their context: schema, topic, field)."""

    verb = "handle"

    def __init__(self, reason: str, *, schema: str, topic: str | None = None, field: str | None = None) -> None:
        self.reason = reason
        self.schema = schema
        self.topic = topic
        self.field = field
        at = f" (field {field!r})" if field else ""
        super().__init__(f"cannot {self.verb} {_where(schema, topic)}{at}: {reason}")

    def __reduce__(self):  # keyword-only arguments: keep the exception picklable (multiprocessing, logging)
        return (_rebuild, (type(self), self.reason, self.schema, self.topic, self.field))


class DecodeError(_CodecError):
    """A payload or message cannot be decoded: truncated, garbage, the wrong type, inconsistent sizes.

    Parameters
    ----------
    reason : str
        What is wrong.
    schema : str
        Message type name the payload was decoded as, e.g. ``"sensor_msgs/msg/Image"``.
    topic : str, optional
        Topic the payload came from, e.g. ``"rover/stereo/left/image_raw"``.
    field : str, optional
        The offending field, e.g. ``"step"``.

    Examples
    --------
    >>> str(DecodeError("truncated", schema="sensor_msgs/msg/Image", topic="rover/stereo/left/image_raw"))
    'cannot decode rover/stereo/left/image_raw as sensor_msgs/msg/Image: truncated'
    """

    verb = "decode"


class EncodeError(_CodecError):
    """A message cannot be encoded (a field of the wrong type or out of range).

    Parameters as for :class:`DecodeError`.
    """

    verb = "encode"


class UnknownSchemaError(SchemaError, KeyError):
    """A message type name the typestore does not know (``schema``), e.g. from a foreign MCAP file."""

    def __init__(self, schema: str, *, topic: str | None = None) -> None:
        self.schema = schema
        self.topic = topic
        on = f" (topic {topic})" if topic else ""
        super().__init__(f"unknown message type {schema!r}{on}")

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])

    def __reduce__(self):
        return (_rebuild_unknown, (type(self), self.schema, self.topic))


class UnknownTopicError(SchemaError, KeyError):
    """A topic name that is not in the project's topic table (``topic``)."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        super().__init__(f"unknown topic {topic!r}")

    def __str__(self) -> str:
        return str(self.args[0])


def _rebuild(cls, reason, schema, topic, field):
    return cls(reason, schema=schema, topic=topic, field=field)


def _rebuild_unknown(cls, schema, topic):
    return cls(schema, topic=topic)
