"""MER PDS3 products: label parsing, image, camera model, pose, and the App. C product-id tables."""

from __future__ import annotations

import datetime as dt
import re

import numpy as np
import pytest

from pipeline.sensors.cahvor import CAHVOR, CAHVORE
from pipeline.sensors.pds import PDSError, decode_counter, decode_mer_product_id, parse_label, read_pds3

FIXTURE = "mer_hazcam_crop.IMG"  # real 1F483288473EFFCMUFP1214L0M1 label, 64x64 centre crop (tests/data/README.md)
REAL = {
    "1F483288473EFFCMUFP1214L0M1.IMG": CAHVORE,
    "1F490747543EFFCNY9P1214L0M1.IMG": CAHVORE,
    "1N491020376ILFCNY9P0706L0M1.IMG": CAHVOR,
    "1N491020834ILFCNY9P0706L0M1.IMG": CAHVOR,
    "1P491287702ILFCNY9P2584L2M1.IMG": CAHVOR,
}


def test_fixture_parses(test_data):
    data = (test_data / FIXTURE).read_bytes()
    p = read_pds3(data)
    assert p.image.shape == (64, 64) and p.image.dtype == np.uint16
    # big-endian samples at record ^IMAGE = 14 (1-based) of 2048 bytes
    expected = np.frombuffer(data, ">u2", count=64 * 64, offset=13 * 2048).reshape(64, 64)
    np.testing.assert_array_equal(p.image, expected)
    assert 0 < p.image.min() and p.image.max() < 4096  # 12-bit data
    m = p.camera_model
    assert isinstance(m, CAHVORE) and (m.mtype, m.linearity) == (3, 0.37)
    np.testing.assert_allclose(m.e, [0.001442, 0.001522, 0.000483])
    assert p.motion_counter == (194, 835, 1, 0, 0)
    pose = p.rover_pose
    assert (pose.name, pose.reference) == ("ROVER_FRAME", "SITE_FRAME")
    np.testing.assert_allclose(pose.offset, [-84.1293, -26.1436, 3.59172])
    rot = pose.rotation
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
    assert p.product_id == "1F483288473EFFCMUFP1214L0M1"
    assert p.label["IMAGE"]["SAMPLE_BIT_MASK"] == 0b0000111111111111  # radix value 2#...#
    assert p.label["PMA_ARTICULATION_STATE"]["ARTICULATION_DEVICE_ANGLE"][:2] == (-0.00469613, -0.412906)


def test_label_values_and_multiline_strings():
    label = parse_label(
        'A = 1\nB = "two\n     lines"\n/* c */ GROUP = G\n  X = (1, 2.5,\n  3 <m>)\n  Y = SYM\nEND_GROUP = G\nEND\n'
    )
    assert label == {"A": 1, "B": "two lines", "G": {"X": (1, 2.5, 3), "Y": "SYM"}}


def test_errors_name_the_keyword(test_data):
    data = (test_data / FIXTURE).read_bytes()
    with pytest.raises(PDSError, match=r"src.IMG: \^IMAGE: .*truncated"):
        read_pds3(data[:-100], source="src.IMG")
    broken = data.replace(b"MODEL_COMPONENT_3 ", b"MODEL_COMPONENT_X ", 1)
    with pytest.raises(PDSError, match="MODEL_COMPONENT_3: missing") as info:
        read_pds3(broken)
    assert info.value.keyword == "MODEL_COMPONENT_3"
    start = re.search(rb"(?m)^OBJECT += IMAGE\s*$", data).start()
    no_lines = data[:start] + data[start:].replace(b"  LINES ", b"  LINEZ ", 1)
    with pytest.raises(PDSError, match="LINES"):
        read_pds3(no_lines)
    with pytest.raises(PDSError, match="PDS_VERSION_ID"):
        read_pds3(b"\x00" * 100)


def test_thesis_product_id_example():
    p = decode_mer_product_id("2P126471340EDN0000P2303L5M1")
    assert (p.spacecraft, p.camera, p.eye) == ("Spirit", "PANCAM", "Left")
    assert p.filter_wavelength_nm == 535.0 and p.filter_name.startswith("535nm")
    assert (p.product_type, p.is_edr, p.product_type_name) == ("EDN", True, "Down-sampled EDR")
    assert (p.site, p.position) == (0, 0)
    assert (p.sequence, p.sequence_range) == ("P2303", "PANCAM sequences")
    assert p.sequence_letter_meaning == "PMA & Remote Sensing Instrument"
    assert (p.producer, p.version, p.sclk) == ("MIPL (OPGS) at JPL", "1", 126471340)
    # Spirit landed 2004-01-04 04:35 UTC; this lander image is from a few hours later
    assert dt.datetime(2004, 1, 4, 4, 35, tzinfo=dt.UTC) < p.sclk_utc < dt.datetime(2004, 1, 4, 12, tzinfo=dt.UTC)


def test_product_type_flags_and_counters():
    rdr = decode_mer_product_id("2P134351518RAD2500P2536L2C1")
    assert not rdr.is_edr and not rdr.is_linearized and rdr.producer == "Cornell University"
    lin = decode_mer_product_id("1N491020376FFLCNY9P0706L0M1")
    assert lin.is_linearized and not lin.is_thumbnail
    assert decode_mer_product_id("1N491020376ETHCNY9P0706L0M1").is_thumbnail
    assert decode_counter("99") == 99 and decode_counter("A0") == 100 and decode_counter("CM") == 194
    with pytest.raises(ValueError, match="name"):
        decode_mer_product_id("2P126471340EDN0000P2303L5M")


@pytest.mark.data
def test_real_products(real_data):
    folder = real_data("mer_pds")
    for name, model_type in REAL.items():
        p = read_pds3((folder / name).read_bytes(), source=name)
        assert p.image.shape == (1024, 1024) and p.image.max() < 4096, name
        assert type(p.camera_model) is model_type, name
        m = p.camera_model
        uv = m.project((m.c + 10 * m.a)[None])[0]
        assert np.hypot(uv[0] - m.hc, uv[1] - m.vc) < 0.5, name
        ident = decode_mer_product_id(name)
        # the id's site / position count are the label's SITE and DRIVE motion counters
        assert (ident.site, ident.position) == p.motion_counter[:2], name
        assert ident.sclk == int(p.label["SPACECRAFT_CLOCK_START_COUNT"]), name
        assert ident.spacecraft == "Opportunity" and ident.producer == "MIPL (OPGS) at JPL"
    pancam = decode_mer_product_id("1P491287702ILFCNY9P2584L2M1")
    assert pancam.filter_wavelength_nm == 753.0  # the label says FILTER_NAME = PANCAM_L2_753NM
    assert decode_mer_product_id("1F483288473EFFCMUFP1214L0M1").sequence_range == "HAZCAM sequences"
