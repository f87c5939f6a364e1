# terrain-fusion: the eclipse/zenoh router and one container per service, all from one image (Dockerfile).
#
#   docker compose up --build        replay the bundled traverse once (lockstep, as fast as possible) through every
#                                    service; results in ./results/beach/ (a rosbag2 folder) and ./results/beach.rrd
#   docker compose --profile rover up zenoh capture
#                                    on the rover: the router and live capture only (see deploy/README.md)
#
# Multicast does not cross Docker networks, so every service connects to the router as a client at tcp/zenoh:7447
# (ARCHITECTURE.md, "Services and how they start"). The router's tag is pinned to the eclipse-zenoh version of the Python services (a test checks it).
# The router's port is published on the host's loopback only; set ZENOH_PUBLISH to the radio's address (or 0.0.0.0)
# on the rover so that a ground station can connect its services to tcp/ROVER:7447.

x-terrain: &terrain
  image: terrain-fusion:latest
  build: .
  init: true
  stop_signal: SIGINT
  restart: unless-stopped
  user: "${TERRAIN_UID:-1000}:${TERRAIN_GID:-1000}"
  environment:
    OMP_NUM_THREADS: "1"
    OPENBLAS_NUM_THREADS: "1"
  volumes:
    - ./recordings:/data/recordings:ro
    - ./results:/data/results
  depends_on:
    - zenoh

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["--listen", "tcp/[::]:7447", "--no-multicast-scouting"]
    ports:
      - "${ZENOH_PUBLISH:-127.0.0.1}:7447:7447"

  features:
    <<: *terrain
    command: service features --connect tcp/zenoh:7447

  classify-color:
    <<: *terrain
    command: service classify --modality color --connect tcp/zenoh:7447

  classify-texture:
    <<: *terrain
    command: service classify --modality texture --connect tcp/zenoh:7447

  classify-range:
    <<: *terrain
    command: service classify --modality range --connect tcp/zenoh:7447

  fuse:
    <<: *terrain
    command: service fuse --connect tcp/zenoh:7447

  map:
    <<: *terrain
    command: service map --connect tcp/zenoh:7447

  learn:
    # near-to-far learning ([learn]): the wheels' IMU and state label the cells the cameras saw
    <<: *terrain
    command: service learn --connect tcp/zenoh:7447

  classify-learned:
    # the learned head, in the version each frame made
    <<: *terrain
    command: service classify --modality learned --connect tcp/zenoh:7447

  ros-images:
    # the classes as standard messages for Foxglove (class-id images, JPEG overlays, the patch cloud), recorded
    <<: *terrain
    command: service ros-images --learned --connect tcp/zenoh:7447

  record:
    # the recorder's default topics plus the patch features (their pixel → patch ids score a run against the labels)
    # and the classes for Foxglove, as `terrain demo` records them
    <<: *terrain
    restart: on-failure
    command: >-
      service record --out /data/results/beach --connect tcp/zenoh:7447
      --topics stereo/left/image_raw stereo/right/image_raw stereo/left/image_raw/compressed
      stereo/right/image_raw/compressed stereo/left/image_rect_color stereo/right/image_rect_color
      stereo/left/image_rect_color/compressed stereo/right/image_rect_color/compressed stereo/left/image_rect
      stereo/right/image_rect stereo/left/image_rect/compressed stereo/right/image_rect/compressed
      stereo/left/camera_info stereo/right/camera_info odom tf_static tf
      stereo/left/labels wheels/front_left/imu wheels/front_right/imu wheels/rear_left/imu wheels/rear_right/imu
      wheels/front_left/state wheels/front_right/state wheels/rear_left/state wheels/rear_right/state
      terrain/class/color terrain/class/texture terrain/class/range terrain/class/block
      terrain/fused/bayes terrain/fused/meta terrain/fused/data terrain/class/learned terrain/learn/model
      terrain/map terrain/map/occupancy terrain/map/cells terrain/done diagnostics terrain/features
      terrain/class/color/ids terrain/class/texture/ids terrain/class/range/ids terrain/class/block/ids
      terrain/class/learned/ids terrain/fused/bayes/ids terrain/fused/meta/ids terrain/fused/data/ids
      terrain/class/color/overlay/compressed terrain/class/texture/overlay/compressed
      terrain/class/range/overlay/compressed terrain/class/block/overlay/compressed
      terrain/class/learned/overlay/compressed terrain/fused/bayes/overlay/compressed
      terrain/fused/meta/overlay/compressed terrain/fused/data/overlay/compressed terrain/patches/points2

  view:
    # the Rerun sink saving an .rrd (its --connect is a Rerun URL, so zenoh's endpoint is --zenoh-connect)
    <<: *terrain
    restart: on-failure
    command: service view --save /data/results/beach.rrd --zenoh-connect tcp/zenoh:7447

  replay:
    # one shot: publishes frame N+1 only after the map's terrain/done for frame N; if it starts before the stages
    # are subscribed it re-sends the frame after --timeout s, and the stages drop duplicate sequences
    <<: *terrain
    restart: "no"
    depends_on:
      - zenoh
      - features
      - classify-color
      - classify-texture
      - classify-range
      - fuse
      - map
      - learn
      - classify-learned
      - record
    command: service replay /data/recordings/beach.mcap --lockstep --fast --timeout 15 --connect tcp/zenoh:7447

  capture:
    # live stereo capture on the rover (profile "rover": not started by a plain `docker compose up`). Map the camera
    # device: IEEE 1394 heads appear as /dev/fw1 (/dev/fw0 is the host controller), USB ones under /dev/bus/usb.
    # Run the processing stages with --live when the source is live (drop stale frames instead of queueing them);
    # `--device ros` relays a ROS 2 stereo driver bridged into zenoh instead (no device mapping needed).
    <<: *terrain
    profiles: ["rover"]
    devices:
      - /dev/fw1:/dev/fw1
      # - /dev/bus/usb:/dev/bus/usb
    command: service capture --device videre --connect tcp/zenoh:7447
