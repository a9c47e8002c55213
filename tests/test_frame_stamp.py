"""The capture stamp drawn into camera images survives JPEG, in Python and in the browser.

Python: :mod:`astro_teleop.common.frame_stamp` encodes into an image, Pillow compresses it to a
real JPEG at qualities from 20 to 95 over busy and flat backgrounds, and the decoder reads the
stamp back exactly; images without a stamp, or with one bit flipped, decode to None.

Browser: the page's own decoder (``services/tracker_gateway/webxr/frame_stamp.js``) runs in
headless Chromium (playwright-core driving Debian's /usr/bin/chromium) on JPEGs the Python
encoder wrote, decoded by Chromium's own JPEG decoder, at full size and drawn at half size.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from astro_teleop.common import frame_stamp as fs

ROOT = Path(__file__).resolve().parents[1]
BROWSER_DIR = ROOT / "tests" / "browser"
PAGE_DIR = ROOT / "services" / "tracker_gateway" / "webxr"
NODE = shutil.which("node")
W, H = 640, 480


def _jpeg(image: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, "JPEG", quality=quality)
    return buf.getvalue()


def _through_jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(_jpeg(image, quality))).convert("RGB"))


def _background(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "noise":
        return rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    if kind == "grey":
        return np.full((H, W, 3), 128, dtype=np.uint8)
    # a scene-like image: big flat areas and edges (the renderer's output)
    img = np.empty((H, W, 3), dtype=np.uint8)
    img[:] = rng.integers(0, 256, 3, dtype=np.uint8)
    for _ in range(30):
        x, y = rng.integers(0, W), rng.integers(0, H)
        img[y : y + rng.integers(5, 200), x : x + rng.integers(5, 200)] = rng.integers(0, 256, 3)
    return img


@settings(max_examples=60, deadline=None)
@given(
    stamp=st.integers(0, fs.STAMP_MODULUS - 1),
    quality=st.sampled_from([20, 40, 60, 80, 95]),
    kind=st.sampled_from(["noise", "grey", "scene"]),
    seed=st.integers(0, 1000),
)
def test_the_stamp_survives_a_real_jpeg(stamp: int, quality: int, kind: str, seed: int) -> None:
    img = _background(kind, seed)
    fs.encode(img, stamp)
    assert fs.decode(img) == stamp  # before compression
    assert fs.decode(_through_jpeg(img, quality)) == stamp


def test_no_stamp_and_a_flipped_bit_decode_to_none() -> None:
    for kind in ("noise", "grey", "scene"):
        assert fs.decode(_through_jpeg(_background(kind, 1), 80)) is None
    img = _background("scene", 2)
    fs.encode(img, 123_456_789)
    for block in (10, 40):  # a stamp bit, a CRC bit
        bad = img.copy()
        x, y = fs.LAYOUT.block_origin(block)
        b = fs.LAYOUT.block_px
        bad[y : y + b, x : x + b] = 255 - bad[y : y + b, x : x + b]
        assert fs.decode(_through_jpeg(bad, 80)) is None, block
    assert fs.decode(np.zeros((10, 10, 3), dtype=np.uint8)) is None  # too small


def test_stamp_values_and_wrap_safe_age() -> None:
    t_ns = 1_765_000_000_123_456_789
    ms = fs.stamp_ms_of(t_ns)
    assert ms == (t_ns // 1_000_000) % 2**32
    assert fs.age_ms(ms, t_ns + 25_000_000) == 25
    assert fs.age_ms(fs.STAMP_MODULUS - 5, 3_000_000) == 8  # across the wrap
    assert fs.bits_of(ms)[:4] == [1, 0, 1, 0] and fs.bits_of(ms)[-4:] == [0, 1, 0, 1]
    assert fs.crc8(b"123456789") == 0xF4  # the CRC-8 (0x07) check value
    with pytest.raises(ValueError, match="cannot hold"):
        fs.encode(np.zeros((20, 640, 3), dtype=np.uint8), 1)


@pytest.mark.skipif(
    NODE is None
    or not Path("/usr/bin/chromium").exists()
    or not (BROWSER_DIR / "node_modules" / "playwright-core").is_dir(),
    reason="needs node, /usr/bin/chromium and `npm ci --prefix tests/browser`",
)
def test_the_page_s_decoder_reads_python_s_jpegs_in_chromium(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    expected: dict[str, int | None] = {}
    for i, (kind, quality) in enumerate(
        [("scene", 80), ("noise", 80), ("grey", 95), ("scene", 30), ("noise", 50)]
    ):
        img = _background(kind, i)
        stamp = int(rng.integers(0, fs.STAMP_MODULUS))
        fs.encode(img, stamp)
        name = f"stamp_{i}.jpg"
        (tmp_path / name).write_bytes(_jpeg(img, quality))
        expected[name] = stamp
    (tmp_path / "none.jpg").write_bytes(_jpeg(_background("scene", 9), 80))
    expected["none.jpg"] = None
    out = subprocess.run(
        [
            str(NODE),
            str(BROWSER_DIR / "frame_stamp_check.mjs"),
            str(PAGE_DIR),
            str(tmp_path),
            *expected,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    reply = json.loads(out.stdout.strip().splitlines()[-1])
    assert reply["ok"], reply
    got = {r["name"]: r for r in reply["results"]}
    for name, stamp in expected.items():
        assert (got[name]["width"], got[name]["height"]) == (W, H)
        assert got[name]["full"] == stamp, (name, got[name])
        assert got[name]["half"] == stamp, (name, got[name])
