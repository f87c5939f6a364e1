"""The terrain map logged: each class-id layer as a segmentation image, the other layers on a colour scale, and the
observed cells as a coloured ``GridMap`` on the ground."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import rerun as rr

from pipeline.classes import UNKNOWN, color_table
from pipeline.mapping.terrain_map import METHODS as MAP_METHODS  # the map layers of class ids; the rest are scalar
from schemas.gridmap import grid_map_layers
from services.runtime.node import Envelope
from services.viewer.convert import class_ids, north_up, quaternion, rotate, segmentation_image
from services.viewer.scene import Scene

__all__ = ["MapLogger", "ground_grid"]

_UNSEEN_CELL = (50, 50, 50, 255)  # map cells never observed, inside the observed cells' box


class MapLogger:
    """``GridMap`` layers as images (+x right, +y up) and the first class-id layer on the ground in 3-D.

    Parameters
    ----------
    scene : Scene
        Where to log.
    class_names : callable
        The class names of the map's class ids now (the latest fused message's).
    """

    def __init__(self, scene: Scene, *, class_names: Callable[[], tuple[str, ...]]) -> None:
        self.scene, self.class_names = scene, class_names

    def grid_map(self, env: Envelope, msg: Any) -> None:
        """Each class-id layer as a segmentation image (+x right, +y up), other layers (cost ...) on a colour scale,
        and the first class-id layer as a coloured ``GridMap`` on the ground in the 3-D view."""
        layers = grid_map_layers(msg, topic=env.topic).layers
        root = self.scene.paths.entity(env.topic)
        names = self.class_names()
        self.scene.context(f"{root}/layers", names)
        grid_logged = False
        for name, layer in layers.items():
            image = north_up(layer)
            path = self.scene.paths.map_layer(name)
            if name in MAP_METHODS:
                ids = class_ids(image)
                self.scene.log(path, segmentation_image(ids))
                ground = None if grid_logged else ground_grid(msg, ids[::-1], color_table(names))
                if ground is not None:
                    self.scene.log(f"{root}/grid", ground, self.scene.frame_of(msg))
                grid_logged = True
            else:
                values = np.nan_to_num(image, nan=0.0).astype(np.float32)
                top = float(values.max()) if values.size and values.max() > 0 else 1.0
                self.scene.log(path, rr.DepthImage(values, meter=1.0, colormap="inferno", depth_range=(0.0, top)))


def ground_grid(msg: Any, ids_y_up: np.ndarray, colors: np.ndarray) -> rr.GridMap | None:
    """A coloured ``rr.GridMap`` (row 0 = smallest y, as rerun lays out grid maps) of the box of observed cells at
    the map's pose (unobserved cells inside it dark); None before any cell is observed.

    Parameters
    ----------
    msg : grid_map_msgs/msg/GridMap
        The map (its ``info``: pose, resolution, lengths).
    ids_y_up : (rows, cols) uint8 array
        A class-id layer, row 0 at the smallest y; 255 where unobserved.
    colors : (256, 3) uint8 array
        The colour of each class id (:func:`pipeline.classes.color_table`).
    """
    seen_rows, seen_cols = np.nonzero(ids_y_up != UNKNOWN)
    if seen_rows.size == 0:
        return None
    r0, r1, c0, c1 = seen_rows.min(), seen_rows.max() + 1, seen_cols.min(), seen_cols.max() + 1
    box = ids_y_up[r0:r1, c0:c1]
    rgba = np.dstack((colors[box], np.full(box.shape, 255, np.uint8)))
    rgba[box == UNKNOWN] = _UNSEEN_CELL
    pose, res = msg.info.pose, float(msg.info.resolution)
    q = quaternion(pose.orientation)
    centre = np.array([pose.position.x, pose.position.y, pose.position.z])
    corner = np.array([-msg.info.length_x / 2 + c0 * res, -msg.info.length_y / 2 + r0 * res, 0.0])
    return rr.GridMap(
        data=np.ascontiguousarray(rgba).tobytes(),
        format=rr.components.ImageFormat(
            width=box.shape[1], height=box.shape[0], color_model="RGBA", channel_datatype="U8"
        ),
        cell_size=res,
        translation=(centre + rotate(q, corner)).tolist(),
        quaternion=rr.Quaternion(xyzw=q),
    )
