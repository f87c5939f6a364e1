"""``terrain pds-info``: decode MER PDS3 products: product id (App. C tables), image, camera model, rover pose."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pipeline.sensors.cahvor import CAHV
from pipeline.sensors.pds import MERProductId, decode_mer_product_id
from services.io.stereo_data import load_pds_product


def describe(path: Path) -> str:
    """A human-readable description of one product."""
    product = load_pds_product(path)
    img = product.image
    lines = [f"{path.name}"]
    pid = _product_id(path.stem, product.product_id)
    if pid is None:
        lines.append(f"  product id {product.product_id!r} is not a MER product id")
    else:
        lines.append(
            f"  {pid.spacecraft}, {pid.camera} {pid.eye} eye, filter {pid.filter_name or pid.filter_code}"
            f"{f' ({pid.filter_wavelength_nm:g} nm)' if pid.filter_wavelength_nm else ''}; sclk {pid.sclk}, "
            f"{pid.product_type} ({pid.product_type_name or '?'}), site {pid.site} position {pid.position}, "
            f"sequence {pid.sequence} ({pid.sequence_range or pid.sequence_letter_meaning}), "
            f"producer {pid.producer}, version {pid.version}"
        )
    lines += [
        f"  image {img.shape[-1]}x{img.shape[-2]} {img.dtype}, values {int(img.min())}..{int(img.max())}",
    ]
    model = product.camera_model
    if model is not None:
        lines.append(
            f"  camera model {type(model).__name__}: C={np.round(model.c, 4).tolist()} "
            f"A={np.round(model.a, 4).tolist()}"
        )
        if isinstance(model, CAHV):
            lines.append(
                f"  Hs {model.hs:.4f}  Hc {model.hc:.4f}  Vs {model.vs:.4f}  Vc {model.vc:.4f}  theta {model.theta:.4f}"
            )
    if product.rover_pose is not None:
        pose = product.rover_pose
        lines.append(
            f"  rover pose in {pose.reference}: offset {np.round(pose.offset, 3).tolist()} m, "
            f"quaternion {np.round(pose.quaternion, 4).tolist()}"
        )
    if product.motion_counter is not None:
        lines.append(f"  rover motion counter {list(product.motion_counter)}")
    return "\n".join(lines)


def _product_id(stem: str, label_id: str | None) -> MERProductId | None:
    """Decode the file name as a MER product id, else the label's PRODUCT_ID; None when neither is one."""
    for candidate in (stem, label_id):
        try:
            return decode_mer_product_id(str(candidate))
        except ValueError:
            continue
    return None


def run(args: argparse.Namespace) -> int:
    """Describe every file given."""
    for path in args.files:
        print(describe(path))
    return 0
