"""The bus over a real zenoh router on loopback: another robot's keys taken as our topics (``--remap``)."""

import queue
import time

import numpy as np
import pytest

from schemas import topics as T
from schemas.images import image_msg
from services.runtime.bus import Bus, BusOptions
from services.runtime.bus_flags import input_remap
from services.runtime.node import out


def test_a_remapped_key_arrives_as_our_topic_and_ours_still_does(router):
    remap = input_remap(["/camera/left/image_raw=rover/stereo/left/image_raw"], "rover")
    assert remap == {"camera/left/image_raw": T.LEFT_IMAGE}
    theirs = Bus(BusOptions(mode="client", connect=(router,), namespace=""))
    ours = Bus(BusOptions(mode="client", connect=(router,)))
    sink = Bus(BusOptions(mode="client", connect=(router,), remap=remap))
    try:
        inbox: queue.Queue = queue.Queue()
        sink.subscribe([T.LEFT_IMAGE], inbox)
        time.sleep(0.5)  # the subscriptions reach the router
        img = image_msg(np.full((2, 3, 3), 7, np.uint8), stamp_ns=5, frame_id="cam")
        theirs.publish(out("camera/left/image_raw", img, 3, 1.5))
        ours.publish(out(T.LEFT_IMAGE, img, 4, 2.5))
        got = sorted((inbox.get(timeout=5.0) for _ in range(2)), key=lambda e: e.sequence)
        assert [(e.topic, e.sequence, e.source_time) for e in got] == [(T.LEFT_IMAGE, 3, 1.5), (T.LEFT_IMAGE, 4, 2.5)]
        assert got[0].decode().data.tobytes() == bytes([7] * 18)
    finally:
        for bus in (theirs, ours, sink):
            bus.close()


@pytest.mark.parametrize("item, error", [("camera/left", "expected FROM=TO"),
                                         ("a=stereo/left/nope", "is not one of our topics")])
def test_a_bad_remap_is_refused_naming_it(item, error):
    with pytest.raises(ValueError, match=error):
        input_remap([item], "rover")
