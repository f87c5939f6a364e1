"""The flags of ``terrain demo``, ``up``, ``service NAME`` (every streaming service) and ``capture``."""

from __future__ import annotations

import argparse
from pathlib import Path

from schemas import topics as T
from services.cli.flags import add_bus_arguments, add_recording, add_remap, add_time_range, command
from services.runtime.bus_flags import DEFAULT_ROUTER, RERUN_GRPC_PORT, WEB_VIEWER_PORT, add_ros2_argument
from services.runtime.paths import REPO_ROOT, RESULTS_DIR

BUNDLES_DIR = REPO_ROOT / "recordings"
"""Where the named model bundles live: ``recordings/<name>.models`` (``beach``, ``mars``, ``navcam``)."""
BUNDLE_SUFFIX = ".models"


def register(sub: argparse._SubParsersAction) -> None:
    """``demo``, ``up``, ``service`` and ``capture``."""
    _demo(sub)
    _up(sub)
    _service(sub)
    add_capture(sub)


def _demo(sub: argparse._SubParsersAction) -> None:
    d = command(
        sub,
        "demo",
        "services.commands.demo:run_demo",
        "the main job: stream the bundled traverse through every service, record, score",
        doc="services.commands.demo",
    )
    d.epilog = DEMO_EXIT_CODES
    add_recording(d, "recording to replay")
    d.add_argument("--config", type=Path, help="pipeline.toml")
    add_models(d)
    d.add_argument(
        "--name",
        default=None,
        help="results/<name>/ (a rosbag2 folder: metadata.yaml, <name>_0.mcap) and results/<name>.rrd "
        "(default: the recording's stem, beach for the bundled one; <stem>-2, -3 ... when "
        "results/<stem>* came from another recording)",
    )
    d.add_argument("--results", type=Path, default=RESULTS_DIR, help="results folder")
    d.add_argument("--max-frames", type=int, help="replay only the first N frames")
    add_remap(
        d,
        "rename a topic of the recording to the pipeline's, e.g. /cam/left/image_raw=stereo/left/image_raw "
        "(repeatable; `terrain info FILE` suggests them)",
    )
    d.add_argument(
        "--window",
        type=int,
        default=3,
        metavar="N",
        help="frames in flight in lockstep (default 3: the stages overlap successive frames; 1 = one at a time)",
    )
    d.add_argument("--no-rrd", action="store_true", help="do not write results/<name>.rrd")
    d.add_argument(
        "--compose",
        action="store_true",
        help="the classifiers, fuse, the map and the learned head in one process (terrain service compose): what "
        "one sends another goes to it as a call; less CPU a frame on a small machine",
    )
    add_ros2_argument(d)
    add_live_view(d)
    d.add_argument(
        "--linger",
        type=float,
        default=None,
        metavar="S",
        help="with --view/--web: keep serving S seconds after the run (default: until Ctrl-C; 0: stop)",
    )


def _up(sub: argparse._SubParsersAction) -> None:
    u = command(
        sub,
        "up",
        "services.commands.demo:run_up",
        "start the router and every processing service (and optionally record/view) for a recording or a "
        "live source; Ctrl-C stops them",
        doc="services.commands.demo",
    )
    u.add_argument("--config", type=Path, help="pipeline.toml")
    add_models(u)
    u.add_argument("--listen", default=None, help="router endpoint (default: a free tcp/127.0.0.1 port)")
    u.add_argument("--record", type=Path, help="also record to this rosbag2 folder (or FILE.mcap)")
    u.add_argument("--save-rrd", type=Path, help="also run the Rerun sink, saving to this .rrd")
    u.add_argument("--live", action="store_true", help="live source: stages drop stale frames (newest wins)")
    add_ros2_argument(u)
    add_live_view(u)
    add_input_remap(u)


DEMO_EXIT_CODES = """exit status:
  0    the run mapped frames
  2    a user error: a bad flag, file, config or model bundle (one line on stderr)
  3    no topic of the recording matched the left image (the closest topics and the --remap to use are printed),
       or it has no right image and [features] is not mono (the pipeline.toml lines are printed); nothing started
  4    the run mapped no frame: why is printed ("0 of 6 frames mapped: 6 refused by features: bad_input ...")
  130  interrupted (Ctrl-C, SIGTERM)"""
"""The ``terrain demo --help`` epilog: its exit codes (``services.commands.demo.EXIT_*``; a test checks)."""


def bundle_names(folder: Path = BUNDLES_DIR) -> tuple[str, ...]:
    """The names of the bundles in ``folder``: every ``<name>.models`` folder holding a ``bundle.json``."""
    return tuple(
        sorted(p.name[: -len(BUNDLE_SUFFIX)] for p in folder.glob(f"*{BUNDLE_SUFFIX}") if (p / "bundle.json").is_file())
    )


def resolve_models(value: str | Path, folder: Path = BUNDLES_DIR) -> Path:
    """The bundle folder ``--models`` names: a bundle name (``beach``, ``mars``, ``navcam``:
    ``recordings/<name>.models``) or a folder path, as given.

    A bare word (no path separator) that is neither a bundle name nor an existing folder is refused with the names
    there are; a path that does not exist is left to the bundle reader (which names what is missing).

    Raises
    ------
    argparse.ArgumentTypeError
        One line: the unknown name and the bundle names.
    """
    text = str(value)
    names = bundle_names(folder)
    if text in names:
        return folder / f"{text}{BUNDLE_SUFFIX}"
    path = Path(text)
    if path.is_dir() or any(sep in text for sep in ("/", "\\")) or text.endswith(BUNDLE_SUFFIX):
        return path
    raise argparse.ArgumentTypeError(
        f"unknown model bundle {text!r}: not a folder, nor one of the bundles "
        f"{', '.join(names) or '(none)'} (recordings/<name>{BUNDLE_SUFFIX})"
    )


MODELS_HELP = (
    "model bundle: a name, {names} (recordings/<name>.models: the synthetic beach's rock, sand, grass; "
    "MarsScapes colour rock, sand, mixed; AI4Mars gray Navcam soil, bedrock, sand), or a bundle folder "
    "(bundle.json + arrays.npz, from `terrain train`)"
)
"""The ``--models`` help of every command that takes a bundle (``{names}``: the bundle names)."""


def models_help(default: str) -> str:
    """:data:`MODELS_HELP` with the bundle names and ``default`` (what is taken without the flag)."""
    return MODELS_HELP.format(names=", ".join(bundle_names()) or "none") + f"; default: {default}"


def add_models(parser: argparse.ArgumentParser) -> None:
    """``--models NAME|DIR`` of ``demo``, ``up`` and the processing stages: the bundle every stage runs."""
    parser.add_argument(
        "--models",
        type=resolve_models,
        default=None,
        metavar="NAME|DIR",
        help=models_help("the models key of --config, else recordings/beach.models"),
    )


def add_live_view(parser: argparse.ArgumentParser) -> None:
    """``--view`` / ``--web`` of ``demo`` and ``up``: the viewer serves the run live, on loopback."""
    parser.add_argument(
        "--view",
        action="store_true",
        help="serve the run live to Rerun viewers over gRPC on 127.0.0.1:--view-port (open it with "
        f"`rerun rerun+http://127.0.0.1:{RERUN_GRPC_PORT}/proxy`)",
    )
    parser.add_argument(
        "--web",
        action="store_true",
        help="also serve Rerun's web viewer on 127.0.0.1:--web-port pointed at the run (implies "
        "--view; the URL is printed)",
    )
    parser.add_argument(
        "--view-port", type=int, default=RERUN_GRPC_PORT, help=f"gRPC port of --view (default {RERUN_GRPC_PORT})"
    )
    parser.add_argument(
        "--web-port", type=int, default=WEB_VIEWER_PORT, help=f"HTTP port of --web (default {WEB_VIEWER_PORT})"
    )


def _service(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "service",
        help="run one streaming service (features, classify, fuse, map, learn, replay, record, view, router), or "
        "several stages in one process (compose)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.doc_module = "services.commands.service"
    services = p.add_subparsers(dest="service", metavar="NAME", required=True)
    fp = _stage(services, "features", "stereo pairing, disparity, points, color/texture/range patch features")
    fp.add_argument("--mono", action="store_true", help="no right camera: image-block patches, no range")
    fp.add_argument("--no-pose", action="store_true", help="do not wait for odometry and tf_static (no map)")
    c = _stage(services, "classify", "one low-level classifier on each frame's patches")
    c.add_argument(
        "--modality",
        required=True,
        choices=(*T.MODALITIES, T.LEARNED),
        help="learned: the near-to-far head of `terrain service learn`, in the version each frame made",
    )
    f = _stage(services, "fuse", "Bayesian, meta-classifier and/or data fusion")
    f.add_argument("--method", nargs="+", choices=T.FUSION_METHODS, help="default: [fuse] methods")
    _stage(services, "map", "successive-frame fusion into a grid map (GridMap, OccupancyGrid, FrameDone)")
    cp = command(
        services,
        "compose",
        "services.commands.service:run_composed",
        "several processing stages in one process, as a ROS 2 component container: what one sends another goes "
        "to it as a call (services.runtime.composed)",
    )
    cp.add_argument(
        "stages",
        nargs="+",
        metavar="STAGE",
        help="features, classify:MODALITY (color, texture, range, block, learned), fuse, map",
    )
    cp.add_argument("--config", type=Path, help="pipeline.toml (default: the bundled traverse's settings)")
    add_models(cp)
    add_serving(cp)
    _stage(
        services,
        "learn",
        "near-to-far learning: the wheels' vibration labels the cells the cameras saw, a "
        "head on their colour and texture is refitted once a second ([learn]; terrain/learn/model)",
    )
    _replay(services)
    _record(services)
    _router(services)
    add_capture(services)
    _view(services)
    _ros_images(services)


def add_serving(p: argparse.ArgumentParser) -> None:
    """What every served stage takes: when to stop, ``--live``, the bus, ``--ros2`` and the input remaps."""
    p.add_argument("--max-messages", type=int, help="stop after this many inputs")
    p.add_argument("--idle-timeout", type=float, help="stop after this many seconds without input")
    p.add_argument(
        "--live",
        action="store_true",
        help="live source: when behind, drop the oldest queued frame whole (odometry, tf, calibration kept)",
    )
    add_bus_arguments(p)
    add_ros2_argument(p)
    add_input_remap(p)


def _stage(sub: argparse._SubParsersAction, name: str, help_text: str) -> argparse.ArgumentParser:
    p = command(sub, name, "services.commands.service:run_stage", help_text)
    p.add_argument("--config", type=Path, help="pipeline.toml (default: the bundled traverse's settings)")
    add_models(p)
    add_serving(p)
    p.set_defaults(stage=name)
    return p


def _replay(sub: argparse._SubParsersAction) -> None:
    p = command(
        sub,
        "replay",
        "services.nodes.replay:main",
        "publish a recording on zenoh frame by frame (real rate, xN, as fast as possible, or lockstep)",
        "Publish a recording's frames (grouped by header stamp, calibration first) on zenoh with the wall "
        "time as source time. --lockstep waits for the map's FrameDone of each frame before the next and "
        "re-sends a frame after --timeout s without one; --window N keeps up to N frames in flight (the "
        "stages overlap successive frames, and no bounded queue overflows).",
    )
    p.add_argument("file", type=Path, help=".mcap file, ROS 1 .bag or rosbag2 folder")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="speed factor: 1 = real rate (default), 2 = twice")
    speed.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--loop", action="store_true", help="start again at the end (sequences keep counting)")
    p.add_argument("--lockstep", action="store_true", help="wait for terrain/done of frame N before frame N+1")
    p.add_argument(
        "--window",
        type=int,
        default=None,
        metavar="N",
        help="lockstep with up to N frames in flight (default: [replay] window of --config, else 1)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="lockstep re-send timeout, s (default: [replay] lockstep_timeout_s of --config, else 10)",
    )
    p.add_argument(
        "--max-resends",
        type=int,
        default=None,
        metavar="N",
        help="lockstep: give a frame up after N re-sends, listing it (default: [replay] max_resends, else 3)",
    )
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help="pipeline TOML (for the timeout)")
    add_time_range(p)
    add_remap(p)
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument(
        "--read-ahead",
        type=float,
        default=None,
        metavar="MB",
        help="MB of frames read before the first is sent, as ros2 bag play fills its read-ahead queue "
        "(default 64; 0: read as they go)",
    )
    p.add_argument(
        "--recording-namespace",
        default=None,
        metavar="NS",
        help="namespace of the topics in the file (default: --namespace)",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=0.5,
        metavar="S",
        help="seconds to keep the session open after the last frame (default 0.5)",
    )
    add_bus_arguments(p)
    add_ros2_argument(p)


def _record(sub: argparse._SubParsersAction) -> None:
    p = command(
        sub,
        "record",
        "services.nodes.record:main",
        "record zenoh topics to a rosbag2 folder or an MCAP file as received (for regression and replay)",
        "Subscribe to the pipeline's topics and write their CDR bytes unchanged (log time = publish time = "
        "header stamp: the data's clock) to a rosbag2 folder as `ros2 bag record -s mcap -o OUT` writes "
        "it (OUT/metadata.yaml, OUT/OUT_0.mcap ...), or to one MCAP file when OUT ends in .mcap. Default: "
        "inputs, patch classes, fused patches, map topics, terrain/done, diagnostics; not disparity, point "
        "clouds or pixel-wise class images unless --all/--topics.",
    )
    p.add_argument(
        "--out", type=Path, required=True, metavar="OUT", help="output rosbag2 folder, or FILE.mcap for one bare file"
    )
    p.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="TOPIC",
        help="record only these topics (relative, e.g. terrain/map, or under the namespace)",
    )
    p.add_argument("--all", action="store_true", help="every topic of the pipeline, disparity and clouds included")
    p.add_argument(
        "--split-size",
        type=float,
        default=None,
        metavar="MB",
        help="new file after MB of message data: OUT/OUT_1.mcap ... (FILE_0000.mcap ... for a bare file)",
    )
    p.add_argument("--split-time", type=float, default=None, metavar="S", help="new file every S seconds of log time")
    p.add_argument("--max-messages", type=int, default=None, metavar="N", help="stop after N messages")
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds without a message (once one has arrived)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--compression",
        choices=("lz4", "zstd", "none"),
        default="lz4",
        help="the MCAP chunks' compression (default lz4: half zstd's CPU for ~40%% more disk; zstd is "
        "what ros2 bag record -s mcap writes by default)",
    )
    add_bus_arguments(p)
    add_input_remap(p)


def _router(sub: argparse._SubParsersAction) -> None:
    p = command(
        sub,
        "router",
        "services.runtime.router:main",
        "run a zenoh router for the services (loopback only by default)",
        "A zenoh router (zenoh-python in router mode, multicast scouting off) that the services reach with "
        "--connect ENDPOINT. Runs until Ctrl-C / SIGTERM.",
    )
    p.add_argument(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (default: the --zenoh-config file's listen/endpoints, else "
        f"{DEFAULT_ROUTER}; give another host only on purpose)",
    )
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="zenoh JSON5 configuration (access control, user/password, TLS: deploy/secure/README.md)",
    )


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``view`` flags: sinks (any several), the server's address, the world frame and the label classes."""
    parser.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the recording to an .rrd file")
    parser.add_argument("--spawn", action="store_true", help="start a Rerun viewer and stream to it")
    parser.add_argument(
        "--connect", metavar="URL", help=f"stream to a viewer, e.g. rerun+http://127.0.0.1:{RERUN_GRPC_PORT}/proxy"
    )
    parser.add_argument("--serve", action="store_true", help="serve the recording over gRPC (loopback by default)")
    parser.add_argument(
        "--serve-host",
        default="127.0.0.1",
        help="address --serve binds (default 127.0.0.1; 0.0.0.0 exposes it to the network)",
    )
    parser.add_argument("--serve-port", type=int, default=RERUN_GRPC_PORT, help="port --serve binds")
    parser.add_argument(
        "--web",
        action="store_true",
        help="also serve Rerun's web viewer on --serve-host:--web-port pointed at the recording "
        "(implies --serve; prints the URL to open)",
    )
    parser.add_argument(
        "--web-port", type=int, default=WEB_VIEWER_PORT, help=f"port of the web viewer (default {WEB_VIEWER_PORT})"
    )
    parser.add_argument(
        "--recording-name",
        metavar="NAME",
        help="the name viewers list the recording as, e.g. 'terrain demo: beach' (default: "
        "'terrain view: <--save file's stem>', else 'terrain view: live')",
    )
    parser.add_argument("--world-frame", default="odom", help="frame of 3-D data naming none (default odom)")
    parser.add_argument(
        "--ground-boxes",
        choices=T.FUSION_METHODS,
        default="bayes",
        help="fusion method whose patches are drawn on the ground in 3-D (default bayes)",
    )
    parser.add_argument(
        "--posteriors",
        action="store_true",
        help="also log each pixel-wise classifier's max posterior (about 0.2 MB a frame each; it takes "
        "terrain/class/<m>/posteriors, 3.7 MB a frame each, in place of the labels-only terrain/class/<m>/image)",
    )
    parser.add_argument(
        "--label-classes", choices=("beach", "mars"), default="beach", help="class names of the ground-truth label ids"
    )
    parser.add_argument("--idle-timeout", type=float, default=None, help="stop after this many seconds without input")


def _view(sub: argparse._SubParsersAction) -> None:
    v = command(
        sub,
        "view",
        "services.nodes.view:main_cli",
        "the Rerun sink: every stage on the frame timeline",
        doc="services.nodes.view",
    )
    add_view_arguments(v)
    add_bus_arguments(v, connect_flag="--zenoh-connect")
    add_input_remap(v)


def _ros_images(sub: argparse._SubParsersAction) -> None:
    p = command(
        sub,
        "ros-images",
        "services.nodes.ros_images:main_cli",
        "the classes as standard ROS messages for Foxglove: class-id images, JPEG overlays, a patch cloud",
        doc="services.nodes.ros_images",
    )
    p.add_argument("--config", type=Path, help="pipeline.toml (its [fuse] methods; default: the bundled settings)")
    add_models(p)
    p.add_argument(
        "--modalities",
        nargs="+",
        choices=T.MODALITIES,
        metavar="M",
        help="the modalities the stream runs (default: the bundle's)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        choices=T.FUSION_METHODS,
        metavar="M",
        help="the fusion methods it runs (default: [fuse] methods)",
    )
    p.add_argument("--learned", action="store_true", help="also the learned head (terrain/class/learned)")
    p.add_argument("--jpeg-quality", type=int, default=75, metavar="Q", help="of the overlays (default 75)")
    p.add_argument(
        "--overlay-step",
        type=int,
        default=2,
        metavar="N",
        help="the overlays take every N-th pixel along each axis (default 2: 320x240 of a 640x480 "
        "camera, a quarter of the CPU; 1 = full size); the class-id images keep every pixel",
    )
    add_serving(p)


def add_input_remap(parser: argparse.ArgumentParser) -> None:
    """``--remap KEY=TOPIC`` (repeatable) of a service: another robot's zenoh keys taken as our topics."""
    parser.add_argument(
        "--remap",
        dest="bus_remap",
        action="append",
        default=[],
        metavar="KEY=TOPIC",
        help="also take zenoh KEY as our TOPIC, e.g. camera/left/image_raw=stereo/left/image_raw "
        "(another robot's names, as zenoh-bridge-ros2dds publishes them; repeatable)",
    )


def add_capture(sub: argparse._SubParsersAction) -> None:
    """``capture`` (as ``terrain capture`` or ``terrain service capture``)."""
    p = command(
        sub,
        "capture",
        "services.nodes.capture:main",
        "publish a live stereo camera (Videre IEEE-1394, UVC, fake, ROS 2 bridge)",
        doc="services.nodes.capture",
    )
    p.add_argument(
        "--device",
        choices=("videre", "uvc", "fake", "ros"),
        default="videre",
        help="videre: libdc1394 head; uvc: side-by-side cv2.VideoCapture; fake: raw interleaved file; "
        "ros: relay a ROS 2 driver bridged into zenoh (default videre)",
    )
    p.add_argument("--guid", help="videre: camera GUID in hex (default: the first Videre head)")
    p.add_argument("--index", type=int, default=0, help="uvc: camera index (default 0)")
    p.add_argument("--file", type=Path, help="fake: raw frames file; uvc: a side-by-side video file")
    p.add_argument("--svs", type=Path, help="SVS parameter file (.ini); videre default: read from the camera flash")
    p.add_argument("--calibration", type=Path, help="stereo calibration YAML of terrain calibrate (uvc)")
    p.add_argument(
        "--video-mode",
        default="640x480",
        metavar="WxH",
        help="image size per eye, e.g. 640x480 or 320x240 (default 640x480; --mode is zenoh's)",
    )
    p.add_argument("--fps", type=float, default=15.0, help="frame rate (default 15)")
    p.add_argument("--exposure", type=int, help="videre: manual exposure (IIDC units; default auto)")
    p.add_argument("--gain", type=int, help="videre: manual gain (IIDC units; default auto)")
    p.add_argument("--stoc", choices=("none", "rectified", "disparity"), help="videre STOC processing mode")
    p.add_argument("--bayer", choices=("GRBG", "RGGB", "GBRG", "BGGR"), help="videre colour head: Bayer pattern")
    p.add_argument(
        "--left-byte",
        type=int,
        choices=(0, 1),
        default=1,
        help="byte of each 16-bit pixel that is the left eye (default 1, the ROS driver's layout)",
    )
    p.add_argument("--raw", action="store_true", help="publish raw Image on image_raw instead of JPEG compressed")
    p.add_argument(
        "--odom",
        choices=("static", "none"),
        default="static",
        help="static: publish an identity odom per frame (rover at rest); none: the rover publishes it",
    )
    p.add_argument("--mast-height", type=float, default=0.63, help="camera height above base_link, m (tf_static)")
    p.add_argument("--mast-x", type=float, default=0.0, help="camera forward offset from base_link, m")
    p.add_argument("--pitch-deg", type=float, default=15.0, help="downward camera pitch, degrees")
    p.add_argument("--queue", type=int, default=1, help="frames that may wait for the publisher (default 1)")
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    add_remap(p, "ros: bridge key -> our topic, e.g. stereo/left/image=stereo/left/image_raw (repeatable)")
    p.add_argument("--idle-timeout", type=float, help="ros: stop after S seconds without a message")
    p.add_argument("--fake-vanish-after", type=int, help=argparse.SUPPRESS)
    p.add_argument("--linger", type=float, default=0.3, help=argparse.SUPPRESS)
    add_bus_arguments(p)
