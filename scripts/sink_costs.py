"""CPU a frame of the two sinks, ``ros-images`` and the Rerun ``view``, fed the real messages of the bundled traverse.

Runs the first ``--frames`` frames of a recording (default: the bundled beach traverse) through the in-process chain
(``services.nodes.stages.run_in_process``, default configuration, every output made), keeps each message as its CDR
bytes (as a sink receives them over zenoh), and feeds each sink its inputs in order: the first ``--warm`` frames
untimed (first calls, codecs, the recording's statics), then the rest timed by the process's CPU clock (the view's
includes Rerun's own threads: chunk batching and the ``.rrd`` writer). ``--runs`` fresh nodes, one after another in
this process; the minimum and the median of the runs are printed (a shared machine's noise is mostly upwards). What
the bus costs a sink (zenoh receive, envelopes, publishing, its health) is not in these figures: ``terrain bench
--e2e`` measures the services as processes.

    .venv/bin/python scripts/sink_costs.py [--frames 30] [--warm 5] [--runs 5] [--topics]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from itertools import islice
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from services.io.bundles import BundleInfo  # noqa: E402
from services.nodes.replay import recording_envelopes, stamp_envelopes  # noqa: E402
from services.nodes.ros_images import RosImagesNode, default_sources  # noqa: E402
from services.nodes.stages import learning_runs, run_in_process, stream_models  # noqa: E402
from services.nodes.view import ViewNode  # noqa: E402
from services.runtime.config import load_config  # noqa: E402
from services.runtime.node import Envelope, run  # noqa: E402
from services.viewer.layout import blueprint  # noqa: E402
from services.viewer.sinks import open_sink  # noqa: E402


def published(recording: Path, frames: int) -> tuple[list[tuple], tuple[str, ...]]:
    """(topic, type, sequence, source time, CDR bytes, session) of everything the chain published for the first
    ``frames`` frames, inputs included; and the stream's ros-images sources."""
    config = load_config(None)
    models = stream_models(config)
    learned = learning_runs(config, BundleInfo.of(models).class_names)
    sources = default_sources(models.modalities_, config.fuse.methods, learned=learned)
    inputs = [e for envs in islice(recording_envelopes(recording), frames) for e in stamp_envelopes(envs)]
    outputs = run_in_process(config, inputs, models)
    return [(e.topic, e.typename, e.sequence, e.source_time, e.encode(), e.source) for e in outputs], sources


def sink_cpu(make, rows: list[tuple], *, warm: int, per_topic: dict[str, list[float]] | None) -> float:
    """CPU ms a frame of one fresh node over the frames from ``warm`` on (the ones before untimed)."""
    node, close = make()
    inputs = [Envelope(t, ty, s, st, data, source=so) for t, ty, s, st, data, so in rows if t in node.inputs]
    run(node, [e for e in inputs if e.sequence < warm], lambda e: None)
    timed = [e for e in inputs if e.sequence >= warm]
    if per_topic is not None:
        handle = node.handle

        def timed_handle(env: Envelope):
            t = time.thread_time()
            outs = list(handle(env))
            per_topic[env.topic].append(1000 * (time.thread_time() - t))
            return outs

        node.handle = timed_handle
    started = time.process_time()
    run(node, timed, lambda e: None)
    close(node)
    return 1000 * (time.process_time() - started) / max(1, len({e.sequence for e in timed}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recording", type=Path, default=REPO / "recordings" / "beach.mcap")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--warm", type=int, default=5, help="first frames fed untimed")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--topics", action="store_true", help="also each input topic's main-thread ms a frame")
    args = parser.parse_args()
    rows, sources = published(args.recording, args.frames)
    tmp = Path(tempfile.mkdtemp(prefix="sink_costs_"))

    def ros_images():
        node = RosImagesNode(sources)
        node.warm_up()
        return node, lambda n: None

    def view():
        path = tmp / f"view_{time.monotonic_ns()}.rrd"
        node = ViewNode(open_sink(save=path, default_blueprint=blueprint()))
        return node, lambda n: (n.close(), path.unlink())

    print(f"{args.frames - args.warm} timed frames of {args.recording.name} (after {args.warm}), {args.runs} runs")
    for name, make in (("ros_images", ros_images), ("view", view)):
        per_topic: dict[str, list[float]] | None = defaultdict(list) if args.topics else None
        ms = [sink_cpu(make, rows, warm=args.warm, per_topic=per_topic) for _ in range(args.runs)]
        print(f"{name:10s} CPU ms a frame: min {min(ms):5.1f}  median {statistics.median(ms):5.1f}")
        if per_topic:
            frames = args.runs * (args.frames - args.warm)
            for topic, values in sorted(per_topic.items(), key=lambda kv: -sum(kv[1])):
                print(f"    {topic:38s} {sum(values) / frames:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
