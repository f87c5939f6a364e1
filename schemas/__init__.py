"""ROS 2 message definitions (terrain_msgs, grid_map_msgs), the CDR codec and the topic names.

``schemas.errors`` and ``schemas.topics`` are light; the codec (``schemas.codec``: the rosbags typestore, built on
first import in about 0.2 s) and the numpy helpers (``schemas.images``, ``schemas.gridmap``) load when first
used, so a CLI can read topic names without paying for the typestore.
"""

from __future__ import annotations

import importlib
from typing import Any

from schemas.errors import DecodeError, EncodeError, SchemaError, UnknownSchemaError, UnknownTopicError

_LAZY = {
    "TYPESTORE": "schemas.codec",
    "all_typenames": "schemas.codec",
    "decode": "schemas.codec",
    "encode": "schemas.codec",
    "header": "schemas.codec",
    "make": "schemas.codec",
    "msg_class": "schemas.codec",
    "msgdef": "schemas.codec",
    "stamp": "schemas.codec",
    "stamp_ns": "schemas.codec",
    "typename_of": "schemas.codec",
}

__all__ = ["DecodeError", "EncodeError", "SchemaError", "UnknownSchemaError", "UnknownTopicError", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'schemas' has no attribute {name!r}")
