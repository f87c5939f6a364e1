"""``terrain demo`` (the main job) and ``terrain up``: every service as its own process around a zenoh router.

``demo`` starts a zenoh router on a free loopback port, the processing services (features, one classifier per
modality, fuse, map), the recorder and the Rerun sink, each as a supervised process connected as a client; replays
the bundled traverse in lockstep (frame N+1 only after the map has integrated frame N); records to
``results/<name>/`` (a rosbag2 folder: ``metadata.yaml``, ``<name>_0.mcap`` ...) and ``results/<name>.rrd``;
prints the summary (per-modality and fusion accuracy, Table 4-3's successive-frame statistics, frames/s, drops,
restarts). ``up`` starts the same services for a user's recording or
a live source and runs until Ctrl-C.

Before starting anything ``demo`` names the topic of the recording taken for each input (left/right image,
camera_infos, pose source, tf_static, labels) and the model bundle (``--models DIR``, else the config's ``models``;
every service runs it). ``<name>`` is the recording's stem (``beach`` for the bundled traverse) unless ``--name``
is given; results of another recording under that name are never overwritten: ``<stem>-2``, ``-3`` ... are used
(``results/<name>_logs/source.json`` says which recording a name's results came from).

Exit status: 0 the run mapped frames; 2 a user error (a bad flag, file, config or bundle: one line); 3 no topic of
the recording matched the left image, or it has no right image and ``[features]`` is not mono (the closest topics
and the ``--remap`` or the ``pipeline.toml`` lines are printed; nothing was started); 4 the run mapped no frame
(why: the stage and reason of the refusals); 130 interrupted (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import shutil
import threading
import time
import urllib.parse
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from schemas import topics as T
from services.commands.service import COMPOSABLE
from services.errors import BundleError, TerrainError
from services.io.bundles import BundleInfo, read_bundle_info
from services.io.frame_groups import LEFT, RIGHT
from services.io.recording_reader import open_recording
from services.nodes.mapping import CHECKPOINT_ENV
from services.nodes.record import DEFAULT_TOPICS
from services.nodes.stages import learning_runs, stream_models
from services.runtime.bus import Bus, BusOptions
from services.runtime.bus_flags import RERUN_GRPC_PORT, WEB_VIEWER_PORT, input_remap
from services.runtime.config import PipelineConfig, load_config
from services.runtime.launch import ROUTER, RunningPipeline, running_pipeline
from services.runtime.node import new_source_id
from services.runtime.paths import BUNDLED_TRAVERSE, REPO_ROOT
from services.runtime.router import free_endpoint
from services.runtime.signals import stop_on_signals
from services.runtime.supervisor import ServiceFailed, ServiceSpec, Supervisor
from services.runtime.topic_names import parse_remaps

log = logging.getLogger(__name__)

BEACH = BUNDLED_TRAVERSE

EXIT_OK = 0
"""The run mapped frames."""
EXIT_USER_ERROR = 2
"""A bad flag, file, config or bundle (``services.cli.main`` prints it in one line)."""
EXIT_NO_INPUT = 3
"""No topic of the recording matched the left image, or no right image for a stereo ``[features]``: nothing started."""
EXIT_NOTHING_MAPPED = 4
"""The run mapped no frame (every one refused, given up, or none replayed)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C or SIGTERM cut the run short."""
SOURCE_JSON = "source.json"
"""``results/<name>_logs/source.json``: the recording a name's results came from."""


def service_specs(
    endpoint: str,
    config_path: Path | None,
    modalities: tuple[str, ...],
    *,
    record: Path | None,
    rrd: Path | None,
    live_view: LiveView | None = None,
    live: bool = False,
    checkpoint_dir: Path | None = None,
    remap: Sequence[str] = (),
    learning: bool = False,
    record_wheels: bool = True,
    record_class_ids: bool = True,
    models: Path | None = None,
    session: int = 0,
    ros2: int | None = None,
    compose: Sequence[Sequence[str]] = (),
) -> list[ServiceSpec]:
    """The router, the processing services and the optional recorder and viewer, as supervised processes.

    Restart groups (``ServiceSpec.restart_with``): every stage drops re-sent frames it has already handled, so the
    frames that were in flight when a stage died must flow again through the stages upstream of it: those are
    restarted with it (fresh, they hold no state that matters: calibration, odometry and ``tf_static`` come with
    every re-sent frame). The map confirms a re-sent frame it has integrated, so it is not restarted with others;
    a restarted map resumes from ``checkpoint_dir`` (``services.nodes.mapping``: journal + snapshot; it must be empty at
    the start of a run; None: no checkpoint). The router takes the upstream stages with it (frames lost in the
    restart are re-sent); the map, the recorder and the viewer reconnect by themselves (zenoh clients).
    ``remap`` (``KEY=TOPIC`` items) is given to every service but the router: another robot's keys as our topics.
    The viewer runs when there is an ``rrd`` to write or a ``live_view`` to serve (or both). With ``learning`` the
    near-to-far learner and its head's classifier run too (``learn``, ``classify_learned``). They are off the
    lockstep path (the map's FrameDone does not wait for them), so nothing is re-sent for them: each restarts alone,
    the frames in flight when one died have no learned classes, and a restarted learner starts from nothing.
    ``record_wheels`` False leaves the wheels' 100 Hz samples out of the recording, for a replay that has them in
    its own file (on the bundled 1 Hz traverse replayed at ~10 frames/s they are ~4,400 messages a second, ~30 ms of
    the recorder's CPU a frame); a live run's must be recorded to be replayed. ``record_class_ids`` False leaves
    ``ros-images``' per-pixel class ids (``<source>/ids``, mono8 at the camera's size: 1.84 of the 3.33 MB a frame
    the demo recorded) out of the recording, and so unmade (``ros-images`` makes only what is listened to): the
    recording's ``terrain/features`` patch ids and each source's ``PatchClasses`` paint them again, and the overlays
    Foxglove's layout shows are recorded. ``models`` (a bundle folder) is given
    to every processing stage as ``--models`` (None: each takes its config's ``models``). ``session`` (non-zero:
    the run's replay's) pins every service to that source session (``--session``,
    :mod:`services.runtime.sessions`): another client's messages are refused and counted, never a reset.
    ``ros2`` (a ROS 2 domain id) gives every processing stage ``--ros2 DOMAIN`` (:mod:`services.runtime.ros2`),
    and the standard images of the classes (``ros-images``, also run to be recorded) with them. ``compose``: groups of
    processing stages each run as one process (:func:`composed_specs`, :mod:`services.runtime.composed`).
    """
    remaps = [arg for item in remap for arg in ("--remap", item)]
    remaps += ["--session", f"{session:08x}"] if session else []
    common = ["--connect", endpoint, *remaps] + (["--config", str(config_path)] if config_path else [])
    stage = common + (["--models", str(models)] if models is not None else []) + (["--live"] if live else [])
    stage += ["--ros2", str(ros2)] if ros2 is not None else []
    classifiers = tuple(f"classify_{m}" for m in modalities)
    upstream_of_map = ("features", *classifiers, "fuse")
    specs = [ServiceSpec(ROUTER, ["service", "router", "--listen", endpoint], restart_with=upstream_of_map)]
    specs.append(ServiceSpec("features", ["service", "features", *stage]))
    specs += [
        ServiceSpec(f"classify_{m}", ["service", "classify", "--modality", m, *stage], restart_with=("features",))
        for m in modalities
    ]
    specs.append(ServiceSpec("fuse", ["service", "fuse", *stage], restart_with=("features", *classifiers)))
    map_env = {CHECKPOINT_ENV: str(checkpoint_dir)} if checkpoint_dir is not None else None
    specs.append(ServiceSpec("map", ["service", "map", *stage], restart_with=upstream_of_map, env=map_env))
    if learning:
        specs.append(ServiceSpec("learn", ["service", "learn", *stage]))
        specs.append(ServiceSpec("classify_learned", ["service", "classify", "--modality", T.LEARNED, *stage]))
    if record is not None or ros2 is not None:
        # the classes as standard messages for Foxglove and ROS 2 (services.nodes.ros_images), recorded; off the
        # lockstep path
        sources = ["--modalities", *modalities, *(["--learned"] if learning else [])]
        ros = ["--ros2", str(ros2)] if ros2 is not None else []
        specs.append(
            ServiceSpec("ros_images", ["service", "ros-images", *sources, *common, *ros, *(["--live"] if live else [])])
        )
    if record is not None:
        # the recorder's defaults plus the patch features, whose pixel → patch ids score the run against its labels
        topics = recorded_topics(record_wheels=record_wheels, record_class_ids=record_class_ids)
        specs.append(
            ServiceSpec(
                "record",
                ["service", "record", "--out", str(record), "--connect", endpoint, *remaps, "--topics", *topics],
            )
        )
    if rrd is not None or live_view is not None:
        save = ["--save", str(rrd), "--recording-name", f"terrain demo: {Path(rrd).stem}"] if rrd is not None else []
        serve = live_view.flags() if live_view is not None else []
        specs.append(ServiceSpec("view", ["service", "view", *save, *serve, "--zenoh-connect", endpoint, *remaps]))
    for group in compose:
        specs = composed_specs(specs, group, stage)
    return specs


def recorded_topics(*, record_wheels: bool = True, record_class_ids: bool = True) -> list[str]:
    """What the demo's recorder records: the recorder's defaults, the patch features (whose pixel -> patch ids score
    the run against its labels) and the ROS images; without the wheels' samples or the per-pixel class ids when
    asked (:func:`service_specs`)."""
    skipped = set() if record_wheels else {*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()}
    skipped |= set() if record_class_ids else set(T.CLASS_IDS.values())
    return [t for t in (*DEFAULT_TOPICS, T.FEATURES, *T.ROS_IMAGE_TOPICS) if t not in skipped]


def heads(modalities: Sequence[str], learning: bool) -> tuple[str, ...]:
    """The stages after the features one (the classifiers, fuse, the map, with ``learning`` the learned head): the
    group ``terrain demo --compose`` runs as one process."""
    return (*(f"classify_{m}" for m in modalities), "fuse", "map", *(("classify_learned",) if learning else ()))


def composed_specs(specs: list[ServiceSpec], group: Sequence[str], stage_flags: Sequence[str]) -> list[ServiceSpec]:
    """``specs`` with the processing stages named in ``group`` (``features``, ``classify_<m>``, ``fuse``, ``map``)
    as one ``terrain service compose`` process, named ``a+b+...``, where the first of them was: restarted with the
    stages any of them was restarted with, and restarted in their place with any other.

    Raises
    ------
    ValueError
        Naming a stage of ``group`` that ``specs`` does not run, or one that cannot be hosted.
    """
    names = {s.name for s in specs}
    if missing := [n for n in group if n not in names]:
        raise ValueError(f"cannot compose {', '.join(missing)}: not a service of this run ({', '.join(sorted(names))})")
    tokens = [f"classify:{n.removeprefix('classify_')}" if n.startswith("classify_") else n for n in group]
    if bad := [n for n, t in zip(group, tokens, strict=True) if t.partition(":")[0] not in COMPOSABLE]:
        raise ValueError(f"cannot compose {', '.join(bad)}: only features, classify_<m>, fuse and map")
    members = [s for s in specs if s.name in group]
    name = "+".join(group)
    env = {k: v for s in members for k, v in (s.env or {}).items()} or None
    restart = tuple(dict.fromkeys(r for s in members for r in s.restart_with if r not in group))
    composite = ServiceSpec(name, ["service", "compose", *tokens, *stage_flags], restart_with=restart, env=env)
    out = []
    for s in specs:
        if s.name in group:
            out += [composite] if s is members[0] else []
            continue
        out.append(replace(s, restart_with=tuple(dict.fromkeys(name if r in group else r for r in s.restart_with))))
    return out


@dataclass(frozen=True)
class LiveView:
    """The viewer serving the run live: gRPC for native viewers on ``grpc_port``, and with ``web`` Rerun's web
    viewer on ``web_port``, both on loopback."""

    web: bool = False
    grpc_port: int = RERUN_GRPC_PORT
    web_port: int = WEB_VIEWER_PORT

    def flags(self) -> list[str]:
        """The ``terrain service view`` flags."""
        web = ["--web", "--web-port", str(self.web_port)] if self.web else []
        return ["--serve", "--serve-port", str(self.grpc_port), *web]

    def how_to_watch(self) -> list[str]:
        """What to run or open to watch."""
        url = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        lines = [f"watch natively: rerun {url}"]
        if self.web:
            page = f"http://127.0.0.1:{self.web_port}/?url={urllib.parse.quote(url, safe='')}"
            lines.append(f"watch in a browser: {page}")
        return lines


def live_view_of(args: argparse.Namespace) -> LiveView | None:
    """The ``--view`` / ``--web`` flags of ``demo`` and ``up`` as a :class:`LiveView` (None: no live viewer)."""
    if not (getattr(args, "view", False) or getattr(args, "web", False)):
        return None
    return LiveView(web=args.web, grpc_port=args.view_port, web_port=args.web_port)


def linger(live_view: LiveView, seconds: float | None, supervisor: Supervisor) -> None:
    """Keep the viewer serving after the run: ``seconds`` (None: until Ctrl-C / SIGTERM)."""
    for line in live_view.how_to_watch():
        print(line)
    print(
        "the viewer keeps serving " + ("until Ctrl-C" if seconds is None else f"for {seconds:.0f} s (--linger)"),
        flush=True,
    )
    deadline = None if seconds is None else time.monotonic() + seconds
    with stop_on_signals(threading.Event()) as stop:
        while not stop.wait(0.5) and (deadline is None or time.monotonic() < deadline):
            supervisor.poll()


def fresh_folder(path: Path) -> Path:
    """``path`` as an empty folder (the map's checkpoint of a new run must not resume an old one)."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


@contextmanager
def watching(supervisor: Supervisor, period_s: float = 0.5) -> Iterator[threading.Event]:
    """Poll the supervisor in a thread while the body runs (restarting dead services); a service that keeps
    dying sets the yielded stop event, and its ServiceFailed is raised when the body ends."""
    stop, done, failure = threading.Event(), threading.Event(), []

    def watch() -> None:
        while not done.wait(period_s):
            try:
                supervisor.poll()
            except ServiceFailed as exc:
                failure.append(exc)
                stop.set()
                return

    thread = threading.Thread(target=watch, name="supervisor", daemon=True)
    thread.start()
    try:
        yield stop
    finally:
        done.set()
        thread.join()
    if failure:
        raise failure[0]


def health_lines(diagnostics: dict[str, dict[str, str]]) -> list[str]:
    """One line per service that dropped, refused or abstained from anything, counted per reason (its last health
    values)."""
    lines = []
    for name, values in sorted(diagnostics.items()):
        reasons = {
            k: v for k, v in values.items() if k.startswith(("dropped.", "bad.", "abstained.")) and v not in ("0", "")
        }
        if reasons or values.get("dropped_from_queue", "0") != "0":
            counts = ", ".join(f"{k} {v}" for k, v in reasons.items())
            abstained = f", abstained {values['abstained']}" if values.get("abstained", "0") != "0" else ""
            lines.append(
                f"  {name}: dropped {values.get('dropped', '?')}, bad {values.get('bad', '?')}{abstained}"
                + (f" ({counts})" if counts else "")
                + (
                    f", from its queue {values['dropped_from_queue']}"
                    if values.get("dropped_from_queue", "0") != "0"
                    else ""
                )
            )
    return lines


def print_refused(
    refused: dict[int, str],
    given_up: dict[int, str],
    unanswered: int,
    *,
    shown: int = 20,
    unmapped: dict[int, str] | None = None,
) -> None:
    """The frames classified but not mapped (how many, the map's reason), the frames a stage refused, with the
    reason (the first ``shown``), those lockstep gave up, and how many no stage answered."""
    if unmapped:
        print(f"  {len(unmapped)} frames classified, not mapped ({next(iter(unmapped.values()))})")
    for seq, why in list(refused.items())[:shown]:
        print(f"  frame {seq} refused by {why}")
    if len(refused) > shown:
        print(f"  ... and {len(refused) - shown} more (terrain/done in the results)")
    for seq, why in [(s, w) for s, w in given_up.items() if s not in refused][:shown]:  # if the recorder missed it
        print(f"  frame {seq} given up: {why}")
    if unanswered > 0:
        print(f"  {unanswered} frames neither mapped nor refused (see the service logs)")


def chosen_models(config: PipelineConfig, models: Path | None) -> PipelineConfig:
    """``config`` with the bundle of ``--models`` (None: its own ``models``), checked before anything starts.

    Raises
    ------
    BundleError
        A path that is not a folder, or a folder without a readable ``bundle.json`` and ``arrays.npz``.
    """
    folder = Path(models).resolve() if models is not None else config.models
    if not folder.is_dir():
        raise BundleError(
            f"model bundle {folder}: no such folder (a bundle is a folder holding bundle.json and "
            "arrays.npz, written by `terrain train`)"
        )
    read_bundle_info(folder)  # a missing or unreadable bundle.json, said in one line
    if not (folder / "arrays.npz").is_file():
        raise BundleError(f"model bundle {folder}: missing arrays.npz")
    return replace(config, models=folder)


def bundle_line(folder: Path, info: BundleInfo | None = None) -> str:
    """One line naming the bundle a run uses: its path, classes, modalities and what it was trained on
    (:meth:`BundleInfo.describe`)."""
    return f"models: {_shown(folder)}: {(info or read_bundle_info(folder)).describe()}"


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)


def recording_stem(recording: Path) -> str:
    """The name a recording's results take: its file's stem (``beach`` of ``beach.mcap``), a rosbag2 folder's
    name."""
    recording = Path(recording)
    return recording.name if recording.is_dir() else recording.stem


def results_source(results: Path, name: str) -> str | None:
    """The recording the results ``results/<name>.*`` came from (``<name>_logs/source.json``), None when there
    are none or they do not say (results written before the file existed)."""
    try:
        return str(json.loads((results / f"{name}_logs" / SOURCE_JSON).read_text())["recording"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def results_name(results: Path, recording: Path, name: str | None = None) -> tuple[str, str | None]:
    """The name of a run's results in ``results`` and, when it is not the plain one, why.

    ``name`` (``--name``: a name, not a path) is taken as given (the results of another recording under it are
    replaced, and said so). Results of an earlier run that are replaced are always said.
    Else the recording's stem, or ``<stem>-2``, ``<stem>-3`` ... when results under the stem came from another
    recording (re-running the same recording replaces its own results) or would be the recording itself (a
    recording inside the results folder).

    Raises
    ------
    TerrainError
        When ``name`` would write over the recording itself.
    """
    source = str(Path(recording).resolve())

    def is_the_recording(candidate: str) -> bool:  # results/<name>/ would be the recording itself
        return any(str((results / f"{candidate}{ext}").resolve()) == source for ext in ("", ".mcap", ".rrd"))

    if name is not None:
        if name in ("", ".", "..") or Path(name).name != name or "\\" in name:
            raise TerrainError(
                f"--name {name!r}: a name, not a path (the results go in --results DIR as NAME/ and NAME.rrd)"
            )
        if is_the_recording(name):
            raise TerrainError(f"--name {name}: {results / name} is the recording being replayed")
        owner = results_source(results, name)
        if owner not in (None, source):
            return name, f"replacing {results / name}.* of {owner} (--name {name})"
        return name, _replacing(results, name)
    stem = recording_stem(recording)
    candidate, n = stem, 1
    while is_the_recording(candidate) or results_source(results, candidate) not in (None, source):
        n += 1
        candidate = f"{stem}-{n}"
    if candidate == stem:
        return candidate, _replacing(results, candidate)
    owner = "is the recording itself" if is_the_recording(stem) else f"came from {results_source(results, stem)}"
    return candidate, f"{results / stem}.* {owner}: this run writes {results / candidate}.*"


def _replacing(results: Path, name: str) -> str | None:
    """What a run named ``name`` replaces of an earlier run of the same recording (said, never silent), or None."""
    there = [p.name + ("/" if p.is_dir() else "") for p in results_paths(results, name) if p.exists()]
    return f"replacing {' and '.join(there)} of an earlier run of this recording in {results}" if there else None


def results_paths(results: Path, name: str) -> tuple[Path, Path, Path]:
    """What a run named ``name`` writes in ``results`` and replaces: its rosbag2 folder ``<name>/``, an earlier
    version's bare ``<name>.mcap``, its ``<name>.rrd``."""
    return results / name, results / f"{name}.mcap", results / f"{name}.rrd"


def claim_results(results: Path, name: str, recording: Path) -> None:
    """Record that ``results/<name>.*`` come from ``recording`` (``<name>_logs/source.json``)."""
    logs = results / f"{name}_logs"
    logs.mkdir(parents=True, exist_ok=True)
    (logs / SOURCE_JSON).write_text(json.dumps({"recording": str(Path(recording).resolve())}, indent=1) + "\n")


def check_inputs(
    recording: Path, remap: dict[str, str], config: PipelineConfig, namespace: str = T.DEFAULT_NAMESPACE
) -> int | None:
    """Print the topic of ``recording`` taken for each input role; when the pipeline cannot run on it (no left
    image, or no right image for a stereo ``[features]``), say why and what to give, and return
    :data:`EXIT_NO_INPUT` (else None)."""
    from services.commands.tools import info  # the heuristics of `terrain info`

    summary = open_recording(recording, remap=remap).summary()
    types = {t: s.typename for t, s in summary.topics.items()}
    roles = info.find_roles(types, namespace=namespace)
    print(f"inputs of {recording.name}:")
    for role, what in info.matched_inputs(types, namespace=namespace):
        unused = role == "right image" and config.features.mono and "right_image" in roles
        print(f"  {role:<13} {what}" + (" (not used: [features] mono = true)" if unused else ""))
    if "left_image" not in roles:
        sources = {t: s.source for t, s in summary.topics.items()}
        closest, remaps = info.left_image_remaps(types, namespace=namespace, sources=sources)
        wanted = " or ".join(T.topic(k, namespace) for k in (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED))
        if not closest:
            print(
                f"no topic of {recording} matched the left image ({wanted}), and it has no image topic at all "
                "(sensor_msgs/msg/Image or CompressedImage): nothing to classify"
            )
            return EXIT_NO_INPUT
        print(
            f"no topic of {recording} matched the left image ({wanted}); its closest image topics: "
            f"{', '.join(sources.get(t, t) for t in closest)}. Run it with:"
        )
        print(f"  terrain demo {recording} " + " ".join(f"--remap {r}" for r in remaps))
        return EXIT_NO_INPUT
    if "right_image" not in roles and not config.features.mono:
        print(
            f"{recording} has no right image topic, and [features] pairs stereo: every frame would be refused (the "
            "features stage waits for a right image and its camera_info). For a left-only rig, put these two "
            "lines in a pipeline.toml and add --config pipeline.toml:"
        )
        for line in info.MONO_LINES:
            print(f"    {line}")
        return EXIT_NO_INPUT
    return None


def nothing_mapped(
    replayed: int, mapped: int, refused: dict[int, str], given_up: dict[int, str], unmapped: int = 0
) -> str | None:
    """Why a run mapped no frame (``"0 of 6 frames mapped: 6 refused by features: bad_input (frame 0: ...)"``), or
    None when it mapped some or classified some the map cannot place (``unmapped``: image-block patches, which
    is what a run of a camera without range does)."""
    if mapped > 0 or unmapped > 0:
        return None
    if replayed == 0:
        return "0 frames mapped: none replayed (no left image in the recording's range, or --max-frames 0)"
    groups: dict[str, list[tuple[int, str]]] = {}
    for seq, why in refused.items():
        stage, _, rest = why.partition(": ")
        reason, _, detail = rest.partition(": ")
        groups.setdefault(f"{stage}: {reason}", []).append((seq, detail))
    for seq, why in given_up.items():
        if seq not in refused:
            groups.setdefault("lockstep: given_up", []).append((seq, why))
    parts = [f"{len(items)} refused by {key} (frame {items[0][0]}: {items[0][1]})" for key, items in groups.items()]
    unanswered = replayed - sum(len(items) for items in groups.values())
    if unanswered > 0:
        parts.append(f"{unanswered} neither mapped nor refused (see the service logs)")
    return f"0 of {replayed} frames mapped: " + "; ".join(parts)


def run_demo(args: argparse.Namespace) -> int:
    """The streaming demo: check the inputs and the bundle, start, replay in lockstep, stop, score, print (and with
    ``--view`` / ``--web`` keep the viewer serving afterwards); returns the exit status (module docstring)."""
    t_start = time.perf_counter()
    remap = parse_remaps(getattr(args, "remap", []))  # a bad FROM=TO is refused before anything starts
    config = chosen_models(load_config(args.config), getattr(args, "models", None))
    if (code := check_inputs(args.recording, remap, config)) is not None:
        return code
    models = stream_models(config)
    print(bundle_line(config.models))
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    name, why = results_name(results, args.recording, getattr(args, "name", None))
    if why:
        print(why)
    claim_results(results, name, args.recording)
    mcap_out, rrd_out = results / name, (None if args.no_rrd else results / f"{name}.rrd")  # a rosbag2 folder
    for p in results_paths(results, name):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    live_view = live_view_of(args)
    endpoint = free_endpoint()
    checkpoint = fresh_folder(results / f"{name}_logs" / "map_checkpoint")
    session = new_source_id()  # the replay's: every service takes this session's frames only
    learning = learning_runs(config, BundleInfo.of(models).class_names)
    specs = service_specs(
        endpoint,
        args.config,
        models.modalities_,
        record=mcap_out,
        rrd=rrd_out,
        live_view=live_view,
        checkpoint_dir=checkpoint,
        models=config.models,
        learning=learning,
        record_wheels=False,
        record_class_ids=False,
        session=session,
        ros2=getattr(args, "ros2", None),
        compose=(heads(models.modalities_, learning),) if getattr(args, "compose", False) else (),
    )
    supervisor = Supervisor(specs, log_dir=results / f"{name}_logs")
    print(f"starting {len(specs)} services around a zenoh router at {endpoint} (logs in {supervisor.log_dir})")
    replayer = BusOptions(mode="client", connect=(endpoint,), ros2_domain=getattr(args, "ros2", None))
    with running_pipeline(supervisor, endpoint, bus=replayer, node_name="replay", started=_say_compiled) as run:
        stats, t_replay, interrupted = _replay_demo(args, run, config, remap, live_view, session)
        run.bus.close()  # the replay's: nothing more to take while the services stop (and the viewer lingers)
        stop_in_order(supervisor, keep=("view",) if live_view else ())
        summary = _print_demo_summary(args, config, models, mcap_out, stats, t_replay, supervisor)
        if live_view is not None and not interrupted and args.linger != 0:
            linger(live_view, args.linger, supervisor)
    if rrd_out is not None and rrd_out.exists():
        _optimize(rrd_out)
        _print_rrd_rows(rrd_out, stats)
    print(
        f"results: {mcap_out}/ ({sum(f.stat().st_size for f in mcap_out.glob('*')) / 1e6:.1f} MB)"
        + (f", {rrd_out} ({rrd_out.stat().st_size / 1e6:.1f} MB)" if rrd_out and rrd_out.exists() else "")
        + f"; total {time.perf_counter() - t_start:.0f} s; exit codes {supervisor.exit_codes}"
    )
    if interrupted:
        return EXIT_INTERRUPTED
    why_none = nothing_mapped(stats.frames, summary.frames, summary.refused, stats.given_up, len(summary.unmapped))
    if why_none is not None:
        print(why_none)
        return EXIT_NOTHING_MAPPED
    return EXIT_OK


def _print_rrd_rows(rrd: Path, stats: Any) -> None:
    """The saved ``.rrd`` read back: per per-frame entity, its rows against the frames mapped
    (:func:`services.viewer.readback.rows_report`)."""
    from services.viewer.readback import rows_report

    try:
        lines, complete = rows_report(rrd, stats.lockstep.mapped)
    except Exception as exc:  # a recording that cannot be read back is said, the run is not lost
        print(f"{rrd}: cannot read it back ({exc})")
        return
    mapped = len(stats.lockstep.mapped)
    print(
        f"{rrd.name}: every per-frame entity has a row for each of the {mapped} frames mapped"
        if complete
        else f"{rrd.name}: frames missing against the {mapped} mapped:"
    )
    for line in lines:
        print(line)


def _optimize(rrd: Path) -> None:
    """Merge the live stream's small chunks of the saved ``.rrd`` (the viewer loads it faster); a failure only
    warns."""
    from services.viewer.sinks import optimize_rrd

    try:
        before, after = optimize_rrd(rrd)
    except TerrainError as exc:
        log.warning("%s (the .rrd is kept as recorded)", exc)
        return
    log.info("%s: optimized %.1f -> %.1f MB", rrd, before / 1e6, after / 1e6)


SINKS = ("record", "view")
"""The services that write what the others publish: stopped last, once nothing more comes."""
LAST_HEALTH_S = 1.2
"""Seconds after the last frame before stopping: one more round of every service's health (each second)."""
SINK_GRACE_S = 0.5
"""Seconds between stopping the processing services and the sinks."""


def _say_compiled(supervisor: Supervisor) -> None:
    if supervisor.compiled_s is not None:
        print(
            f"compiled the numba kernels once in {supervisor.compiled_s:.1f} s (first run since install): every "
            "service loads them from numba's cache"
        )


def stop_in_order(supervisor: Supervisor, keep: Sequence[str] = ()) -> None:
    """Stop the processing services, then the sinks (which handle what they have received before they close),
    all but ``keep`` (their exit codes: :attr:`Supervisor.exit_codes`)."""
    names = [n for n in supervisor.running if n not in keep]
    t0 = time.perf_counter()
    supervisor.stop([n for n in names if n not in SINKS])
    t1 = time.perf_counter()
    time.sleep(SINK_GRACE_S)  # what the last stages published reaches the sinks
    sinks = [n for n in names if n in SINKS]
    supervisor.stop(sinks)
    if sinks:
        print(
            f"stopped the services in {t1 - t0:.1f} s, then {' and '.join(sinks)} (each writing what it had "
            f"received) in {time.perf_counter() - t1 - SINK_GRACE_S:.1f} s"
        )


def _replay_demo(
    args: argparse.Namespace,
    run: RunningPipeline,
    config: Any,
    remap: dict[str, str],
    live_view: LiveView | None,
    session: int,
) -> tuple[Any, float, bool]:
    """Replay the recording in lockstep on the ready services (``--window`` frames in flight; with a viewer, a
    frame ends once the view has shown it too, so its recording misses nothing); returns the replay statistics,
    its duration [s] and whether Ctrl-C / SIGTERM cut it short."""
    from services.nodes import replay as replay_mod  # needs the zenoh session setup above

    names = [s.name for s in run.supervisor.specs if s.name != ROUTER]
    t_ready = time.perf_counter()
    zygote = run.supervisor.zygote
    forked = (
        f" (forked from one process that loaded their modules once, in {zygote.ready_cpu_s:.1f} s of CPU)"
        if zygote is not None and zygote.ready_cpu_s is not None
        else ""
    )
    print(
        f"all services ready after {run.ready_s:.1f} s{forked}; replaying {args.recording.name} in lockstep "
        f"({args.window} frames in flight)"
    )
    for line in live_view.how_to_watch() if live_view is not None else []:
        print(line, flush=True)
    with watching(run.supervisor) as stop, stop_on_signals(stop):  # SIGINT/SIGTERM: stop replaying, then finish
        stats = replay_mod.replay(
            args.recording,
            run.bus,
            rate=None,
            lockstep=True,
            window=args.window,
            max_frames=args.max_frames,
            remap=remap,
            timeout_s=config.replay.lockstep_timeout_s,
            tolerance_ns=int(config.features.sync_tolerance_ms * 1e6),
            max_resends=config.replay.max_resends,
            stop=stop,
            session=session,
            acks=tuple(n for n in ("view",) if n in names),
            expected=tuple(names),
        )
    t_replay = time.perf_counter() - t_ready
    if stop.is_set():
        print(f"interrupted after {stats.frames} frames: stopping the services, scoring what ran")
    else:
        time.sleep(LAST_HEALTH_S)  # every service's health after the last frame reaches the recorder
    return stats, t_replay, stop.is_set()


def _print_demo_summary(
    args: argparse.Namespace,
    config: Any,
    models: Any,
    mcap_out: Path,
    stats: Any,
    t_replay: float,
    supervisor: Supervisor,
) -> Any:
    """Score the recorded results on the test segment and print the tables, rates, refusals and health; returns
    the :class:`~services.commands.eval.summary.RunSummary`."""
    from services.commands.eval.summary import summarize_run

    meta = {name: dict(v) for name, v in open_recording(args.recording).summary().metadata}
    first_test = int(meta.get("terrain_traverse", {}).get("training_frames", 0))
    summary = summarize_run(mcap_out, models.setup, stream=config.map.stream, first_sequence=first_test)
    print()
    print(summary.markdown(stream=config.map.stream))
    drops = {n: d.get("dropped", "?") for n, d in summary.diagnostics.items()}
    print(
        f"\n{stats.frames} frames replayed in lockstep in {t_replay:.1f} s = {stats.frames / t_replay:.2f} frames/s; "
        f"{stats.resent} re-sent{recorded_once(mcap_out)}; {summary.frames} frames mapped; "
        f"{len(summary.refused)} refused; "
        f"drops per service {drops}; restarts {supervisor.restarts()}"
    )
    unanswered = stats.frames - summary.frames - len(summary.refused) - len(summary.unmapped)
    print_refused(summary.refused, stats.given_up, unanswered, unmapped=summary.unmapped)
    for line in health_lines(summary.diagnostics):
        print(line)
    return summary


def recorded_once(results: Path) -> str:
    """`` (N messages re-sent recorded once)`` from a results folder's ``metadata.yaml``, "" without any."""
    from services.io.recording_bags import DUPLICATES_KEY, bag_info

    n = (bag_info(results).get("custom_data") or {}).get(DUPLICATES_KEY, "0")
    return "" if str(n) in ("0", "") else f" ({n} messages re-sent recorded once)"


INPUT_ROLES: dict[str, tuple[str, ...]] = {
    "left image": LEFT,
    "right image": RIGHT,
    "camera_infos": (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO),
    "pose source": (T.ODOM, T.TF),
    "tf_static": (T.TF_STATIC,),
    "labels": (T.LEFT_LABELS,),
}
"""``terrain up``: the input roles watched on the bus, and the topics that fill each."""
INPUT_WAIT_S = 30.0
"""``terrain up``: seconds after the first input message before the roles still unseen are named."""


class InputWatch:
    """``terrain up``: which of the pipeline's inputs arrive on the bus, each role said once, as its first message
    comes (a live source's topics are not known before it publishes); the roles still missing are named
    :data:`INPUT_WAIT_S` after the first input came.

    Parameters
    ----------
    bus : Bus
        A client of the run's router (with the services' ``--remap`` as its remap); subscribed to the inputs with a
        small queue whose oldest messages are dropped, so a camera's images never pile up here.
    """

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.inbox: queue.Queue = queue.Queue(maxsize=8)
        self.seen: dict[str, list[str]] = {}
        self.first: float | None = None
        self.warned = False
        bus.subscribe([t for topics in INPUT_ROLES.values() for t in topics], self.inbox, drop_oldest=True)

    def poll(self, now: float | None = None) -> list[str]:
        """The lines to print for what arrived since the last call."""
        lines = []
        while True:
            try:
                env = self.inbox.get_nowait()
            except queue.Empty:
                break
            self.first = time.monotonic() if self.first is None else self.first
            role = next(r for r, topics in INPUT_ROLES.items() if env.topic in topics)
            if env.topic not in self.seen.setdefault(role, []):
                self.seen[role].append(env.topic)
                lines.append(f"input {role}: {env.topic} ({env.typename})")
        now = time.monotonic() if now is None else now
        if not self.warned and self.first is not None and now - self.first > INPUT_WAIT_S:
            self.warned = True
            missing = [r for r in INPUT_ROLES if r not in self.seen]
            if missing:
                lines.append(
                    f"no {', '.join(missing)} after {INPUT_WAIT_S:.0f} s of input"
                    + (
                        ": nothing is classified; `terrain info FILE` names the topics to --remap"
                        if "left image" in missing
                        else ""
                    )
                )
        return lines


def run_up(args: argparse.Namespace) -> int:
    """Start the services and supervise them until Ctrl-C (with ``--view`` / ``--web`` the viewer serves the run
    live), saying which inputs arrive; returns 0 (Ctrl-C is how it ends)."""
    config = chosen_models(load_config(args.config), getattr(args, "models", None))
    models = stream_models(config)
    print(bundle_line(config.models))
    endpoint = args.listen or free_endpoint()
    checkpoint = fresh_folder(REPO_ROOT / "results" / "up_logs" / "map_checkpoint")
    bus_remap = input_remap(args.bus_remap, T.DEFAULT_NAMESPACE)  # a bad KEY=TOPIC is refused before anything starts
    live_view = live_view_of(args)
    specs = service_specs(
        endpoint,
        args.config,
        models.modalities_,
        record=args.record,
        rrd=args.save_rrd,
        live=args.live,
        checkpoint_dir=checkpoint,
        remap=args.bus_remap,
        live_view=live_view,
        models=config.models,
        learning=learning_runs(config, BundleInfo.of(models).class_names),
        ros2=getattr(args, "ros2", None),
    )
    supervisor = Supervisor(specs, log_dir=REPO_ROOT / "results" / "up_logs")

    def say_up(supervisor: Supervisor) -> None:
        _say_compiled(supervisor)
        print(
            f"{len(specs)} services up around the zenoh router at {endpoint}; connect a source with "
            f"`terrain service replay FILE --connect {endpoint}` (Ctrl-C stops everything)"
        )
        for line in live_view.how_to_watch() if live_view is not None else []:
            print(line)

    watcher, stop = BusOptions(mode="client", connect=(endpoint,), remap=bus_remap), threading.Event()
    try:
        with running_pipeline(supervisor, endpoint, ready=(), bus=watcher, started=say_up, stop=stop) as run:
            watch = InputWatch(run.bus)
            while not stop.wait(1.0):
                supervisor.poll()
                for line in watch.poll():
                    print(line, flush=True)
            print("stopping")
    finally:
        print(f"restarts: {supervisor.restarts()}; exit codes {supervisor.exit_codes}")
    return EXIT_OK
