"""The transform tree as Rerun relations between named frames: ``tf_static`` / ``tf``, odometry with the rover's
path, and the rover's box at ``base_link``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr

from schemas import topics as T
from services.runtime.node import Envelope
from services.viewer.convert import quaternion
from services.viewer.scene import Scene

__all__ = ["TransformLogger"]

_MAX_PATH = 2_000  # points of the drawn rover path (halved when full: a whole traverse, bounded bytes a frame)
_PATH_STEP_M = 0.05  # the path grows by a point once the rover moved this far
_ROVER_HALF_SIZE = (0.35, 0.25, 0.15)  # the box drawn at base_link [m]


class TransformLogger:
    """``Transform3D`` per child frame, the rover's path; logs the rover's box (static) when made.

    Parameters
    ----------
    scene : Scene
        Where to log.
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._path = np.empty((_MAX_PATH + 1, 3), dtype=np.float32)  # the drawn path: its first _n rows
        self._n = 0
        self._last = np.zeros(3)  # the last point drawn (float64, as it came)
        self._tf_children: set[str] = set()  # child frames a tf_static / tf transform defined: odometry's are not
        box = rr.Boxes3D(
            centers=[[0.0, 0.0, _ROVER_HALF_SIZE[2]]],
            half_sizes=[_ROVER_HALF_SIZE],
            colors=[(255, 200, 0)],
            fill_mode="solid",
        )
        scene.log(scene.paths.rover, box, rr.CoordinateFrame("base_link"), static=True)

    def tf(self, env: Envelope, msg: Any) -> None:
        """Each transform on ``tf_static/<child>`` (static) or ``tf/<child>``: one entity per child frame (Rerun
        refuses a child frame that two entities define), which odometry's transform then leaves alone."""
        static = env.topic == T.TF_STATIC
        for t in msg.transforms:
            child = str(t.child_frame_id)
            parent = str(t.header.frame_id)
            if not child or not parent:
                raise ValueError(f"{env.topic}: transform without frame ids ({parent!r} -> {child!r})")
            self._tf_children.add(child)
            tr = t.transform
            transform = rr.Transform3D(
                translation=[tr.translation.x, tr.translation.y, tr.translation.z],
                quaternion=rr.Quaternion(xyzw=quaternion(tr.rotation)),
                parent_frame=parent,
                child_frame=child,
            )
            self.scene.log(_transform_entity(env.topic, child), transform, static=static)

    def odometry(self, env: Envelope, msg: Any) -> None:
        """The odom -> base_link transform on ``tf/<child>`` (the entity a ``tf`` transform of that child frame would
        go on), unless ``tf_static`` or ``tf`` has defined that child frame already (a bag with both: its ``/tf``
        wins, and no two entities define one frame), and the path so far (a point every 5 cm, at most 2,000 drawn)."""
        pose = msg.pose.pose
        position = (float(pose.position.x), float(pose.position.y), float(pose.position.z))
        if not np.all(np.isfinite(position)):
            raise ValueError(f"{env.topic}: non-finite odometry position {position}")
        parent = str(msg.header.frame_id) or self.scene.world_frame
        child = str(msg.child_frame_id) or "base_link"
        rotation = rr.Quaternion(xyzw=quaternion(pose.orientation))
        if child not in self._tf_children:
            self.scene.log(
                _transform_entity(T.TF, child),
                rr.Transform3D(translation=list(position), quaternion=rotation, parent_frame=parent, child_frame=child),
            )
        path = self.scene.paths.entity(env.topic)
        if self._n and math.hypot(*(position[:2] - self._last[:2])) < _PATH_STEP_M:
            self.scene.log(path, rr.CoordinateFrame(parent))
            return
        self._last = np.array(position)
        self._path[self._n] = position
        self._n += 1
        if self._n > _MAX_PATH:  # every other point kept (the first and, the count odd, the last)
            kept = self._path[: self._n : 2].copy()
            self._n = len(kept)
            self._path[: self._n] = kept
        strip = self._path[: self._n]  # float32 (n, 3), what LineStrips3D makes of the points
        self.scene.log(path, rr.CoordinateFrame(parent), rr.LineStrips3D([strip], radii=0.03, colors=[(255, 200, 0)]))


def _transform_entity(topic: str, child_frame: str) -> str:
    """The entity of the transforms to ``child_frame`` from ``topic`` (``tf`` or ``tf_static``): ``tf/base_link``."""
    return f"{topic}/{rr.escape_entity_path_part(child_frame)}"
