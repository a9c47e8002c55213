"""A capture timestamp drawn into an image as big black and white blocks, robust to JPEG.

Glass-to-glass latency: the robot bridge draws each camera image's capture time into the
image itself, so whatever shows the image (the headset page, a photo of a screen) can read it
back and compare it with its own clock, without trusting any metadata path.

Layout (:data:`LAYOUT`, shared with ``services/tracker_gateway/webxr/frame_stamp.js``): a grid
of ``rows x cols`` square blocks of ``block_px`` pixels, top-left corner of the image, blocks
numbered row by row (48 by default: 2 rows of 24 blocks of 16 px, a 384 x 32 px patch; 16 px
blocks on the 16 px grid match JPEG's 8 x 8 DCT blocks and its 2 x 2 chroma subsampling, so
each block is flat inside the codec). White is a one bit, black a zero::

    blocks 0..3    sync  1 0 1 0       (white and black references, start)
    blocks 4..35   the stamp: capture time in ms modulo 2^32, most significant bit first
    blocks 36..43  CRC-8 (polynomial 0x07, initial 0) of the stamp's 4 bytes, big-endian
    blocks 44..47  sync  0 1 0 1       (references, end)

Decoding averages the luma of each block's central half (away from JPEG's ringing at the
edges), thresholds it halfway between the mean of the eight sync blocks' white and black
levels, requires those levels to differ by at least :data:`MIN_CONTRAST` and every sync block
to read right, then checks the CRC: a patch that is covered, cropped, scaled wrongly or
not there at all decodes to ``None``, never to a wrong stamp (but 1 in 256 random patches that
pass the sync would pass the CRC too).

The stamp wraps every 2^32 ms (~49.7 days): :func:`age_ms` compares it with a clock modulo
2^32, which is exact for ages under 24 days.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STAMP_BITS = 32
CRC_BITS = 8
SYNC_HEAD = (1, 0, 1, 0)
SYNC_TAIL = (0, 1, 0, 1)
MIN_CONTRAST = 64.0
"""Least difference of mean white and mean black sync levels for a decode [0..255 luma]."""
STAMP_MODULUS = 1 << STAMP_BITS


@dataclass(frozen=True)
class StampLayout:
    """Where the code is: ``rows x cols`` blocks of ``block_px`` px from pixel ``(x0, y0)``."""

    block_px: int = 16
    cols: int = 24
    rows: int = 2
    x0: int = 0
    y0: int = 0

    def __post_init__(self) -> None:
        n = len(SYNC_HEAD) + STAMP_BITS + CRC_BITS + len(SYNC_TAIL)
        if self.rows * self.cols != n:
            raise ValueError(f"rows * cols must be {n}, got {self.rows} x {self.cols}")
        if self.block_px < 2 or self.x0 < 0 or self.y0 < 0:
            raise ValueError("block_px must be >= 2 and the origin inside the image")

    @property
    def width_px(self) -> int:
        return self.cols * self.block_px

    @property
    def height_px(self) -> int:
        return self.rows * self.block_px

    def block_origin(self, i: int) -> tuple[int, int]:
        """Top-left pixel ``(x, y)`` of block ``i``."""
        r, c = divmod(i, self.cols)
        return self.x0 + c * self.block_px, self.y0 + r * self.block_px


LAYOUT = StampLayout()


def stamp_ms_of(t_ns: int) -> int:
    """The value drawn for a time ``t_ns`` [ns since the UNIX epoch]: ms modulo 2^32."""
    return (t_ns // 1_000_000) % STAMP_MODULUS


def age_ms(stamp_ms: int, now_ns: int) -> int:
    """How long before ``now_ns`` the stamp was drawn [ms], wrap-safe (for ages < 2^31 ms)."""
    return (stamp_ms_of(now_ns) - stamp_ms) % STAMP_MODULUS


def crc8(data: bytes) -> int:
    """CRC-8, polynomial x^8 + x^2 + x + 1 (0x07), initial value 0, no reflection."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def bits_of(stamp_ms: int) -> list[int]:
    """Every block's bit for ``stamp_ms`` (taken modulo 2^32), in block order."""
    value = stamp_ms % STAMP_MODULUS
    stamp = [(value >> (STAMP_BITS - 1 - k)) & 1 for k in range(STAMP_BITS)]
    crc = crc8(value.to_bytes(4, "big"))
    check = [(crc >> (CRC_BITS - 1 - k)) & 1 for k in range(CRC_BITS)]
    return [*SYNC_HEAD, *stamp, *check, *SYNC_TAIL]


def encode(image: np.ndarray, stamp_ms: int, layout: StampLayout = LAYOUT) -> None:
    """Draw ``stamp_ms`` into ``image`` (``(H, W, 3)`` or ``(H, W)`` uint8, in place).

    Raises:
        ValueError: the image is too small for the layout.
    """
    h, w = image.shape[:2]
    if layout.x0 + layout.width_px > w or layout.y0 + layout.height_px > h:
        raise ValueError(
            f"a {w} x {h} image cannot hold the {layout.width_px} x {layout.height_px} px stamp"
        )
    b = layout.block_px
    for i, bit in enumerate(bits_of(stamp_ms)):
        x, y = layout.block_origin(i)
        image[y : y + b, x : x + b] = 255 if bit else 0


def block_levels(image: np.ndarray, layout: StampLayout = LAYOUT) -> np.ndarray:
    """Mean luma [0..255] of each block's central half, ``(rows * cols,)``."""
    h, w = image.shape[:2]
    if layout.x0 + layout.width_px > w or layout.y0 + layout.height_px > h:
        return np.zeros(0)
    b = layout.block_px
    patch = image[layout.y0 : layout.y0 + layout.height_px, layout.x0 : layout.x0 + layout.width_px]
    patch = np.asarray(patch, dtype=np.float32)
    if patch.ndim == 3:  # Rec. 601 luma of RGB(A)
        patch = patch[..., 0] * 0.299 + patch[..., 1] * 0.587 + patch[..., 2] * 0.114
    lo, hi = b // 4, b - b // 4
    blocks = patch.reshape(layout.rows, b, layout.cols, b)[:, lo:hi, :, lo:hi]
    return blocks.mean(axis=(1, 3)).reshape(-1)


def decode(image: np.ndarray, layout: StampLayout = LAYOUT) -> int | None:
    """The stamp [ms modulo 2^32] drawn in ``image`` (uint8 ``(H, W, 3|4)`` or ``(H, W)``), or
    None when there is no valid code (no sync, too little contrast, CRC mismatch)."""
    levels = block_levels(image, layout)
    if levels.size == 0:
        return None
    n = levels.size
    sync_idx = [*range(len(SYNC_HEAD)), *range(n - len(SYNC_TAIL), n)]
    sync_bits = np.array([*SYNC_HEAD, *SYNC_TAIL])
    sync = levels[sync_idx]
    white, black = sync[sync_bits == 1].mean(), sync[sync_bits == 0].mean()
    if white - black < MIN_CONTRAST:
        return None
    bits = (levels > 0.5 * (white + black)).astype(int)
    if not np.array_equal(bits[sync_idx], sync_bits):
        return None
    data = bits[len(SYNC_HEAD) : len(SYNC_HEAD) + STAMP_BITS]
    check = bits[len(SYNC_HEAD) + STAMP_BITS : len(SYNC_HEAD) + STAMP_BITS + CRC_BITS]
    value = int("".join(map(str, data)), 2)
    crc = int("".join(map(str, check)), 2)
    if crc8(value.to_bytes(4, "big")) != crc:
        return None
    return value
