// Reads the capture timestamp the robot bridge draws into each camera image (the code of
// common/frame_stamp.py; keep the two in step): 2 rows of 24 black/white blocks of 16 px in
// the top-left corner, white = 1:
//   blocks 0..3 sync 1 0 1 0, 4..35 the capture time in ms modulo 2^32 (MSB first),
//   36..43 CRC-8 (poly 0x07) of those 4 bytes big-endian, 44..47 sync 0 1 0 1.
// Pure functions over RGBA pixels (an ImageData's data), no DOM: the page and its tests use
// the same code.

export const FRAME_STAMP_LAYOUT = Object.freeze({ blockPx: 16, cols: 24, rows: 2, x0: 0, y0: 0 });
const SYNC_HEAD = [1, 0, 1, 0];
const SYNC_TAIL = [0, 1, 0, 1];
const STAMP_BITS = 32;
const CRC_BITS = 8;
const MIN_CONTRAST = 64;
const MODULUS = 2 ** 32;

export function crc8(bytes) {
  let crc = 0;
  for (const byte of bytes) {
    crc ^= byte;
    for (let k = 0; k < 8; k++) crc = crc & 0x80 ? ((crc << 1) ^ 0x07) & 0xff : (crc << 1) & 0xff;
  }
  return crc;
}

// Mean Rec. 601 luma of the central half of each block, or null if the region is too small.
// rgba: pixels of a width x height region whose (0, 0) is the image's top-left corner;
// scale: displayed size / original size (1 when reading the image as sent).
export function blockLevels(rgba, width, height, layout = FRAME_STAMP_LAYOUT, scale = 1) {
  const b = layout.blockPx * scale;
  const x0 = layout.x0 * scale, y0 = layout.y0 * scale;
  if (x0 + layout.cols * b > width + 1e-6 || y0 + layout.rows * b > height + 1e-6) return null;
  const levels = new Float64Array(layout.rows * layout.cols);
  for (let i = 0; i < levels.length; i++) {
    const r = Math.floor(i / layout.cols), c = i % layout.cols;
    const xa = Math.round(x0 + c * b + b / 4), xb = Math.round(x0 + c * b + b - b / 4);
    const ya = Math.round(y0 + r * b + b / 4), yb = Math.round(y0 + r * b + b - b / 4);
    let sum = 0, n = 0;
    for (let y = ya; y < Math.max(yb, ya + 1); y++) {
      for (let x = xa; x < Math.max(xb, xa + 1); x++) {
        const k = (y * width + x) * 4;
        sum += 0.299 * rgba[k] + 0.587 * rgba[k + 1] + 0.114 * rgba[k + 2];
        n++;
      }
    }
    levels[i] = sum / n;
  }
  return levels;
}

// The stamp [ms modulo 2^32] in the region, or null when there is no valid code.
export function decodeFrameStamp(rgba, width, height, { layout = FRAME_STAMP_LAYOUT, scale = 1 } = {}) {
  const levels = blockLevels(rgba, width, height, layout, scale);
  if (!levels) return null;
  const n = levels.length;
  const syncIdx = [...SYNC_HEAD.keys(), ...SYNC_TAIL.map((_, k) => n - SYNC_TAIL.length + k)];
  const syncBits = [...SYNC_HEAD, ...SYNC_TAIL];
  let white = 0, black = 0, nw = 0, nb = 0;
  syncIdx.forEach((idx, k) => {
    if (syncBits[k]) { white += levels[idx]; nw++; } else { black += levels[idx]; nb++; }
  });
  white /= nw; black /= nb;
  if (white - black < MIN_CONTRAST) return null;
  const threshold = 0.5 * (white + black);
  const bits = Array.from(levels, (v) => (v > threshold ? 1 : 0));
  if (syncIdx.some((idx, k) => bits[idx] !== syncBits[k])) return null;
  let value = 0;
  for (let k = 0; k < STAMP_BITS; k++) value = value * 2 + bits[SYNC_HEAD.length + k];
  let crc = 0;
  for (let k = 0; k < CRC_BITS; k++) crc = crc * 2 + bits[SYNC_HEAD.length + STAMP_BITS + k];
  const bytes = [(value / 2 ** 24) & 0xff, (value / 2 ** 16) & 0xff, (value / 2 ** 8) & 0xff, value & 0xff];
  return crc8(bytes) === crc ? value : null;
}

// How long before nowMs (a wall clock in ms since the UNIX epoch, e.g. Date.now()) the stamp
// was drawn [ms], wrap-safe. Meaningful when the robot's and this machine's clocks agree.
export function frameStampAgeMs(stampMs, nowMs) {
  return (((Math.floor(nowMs) - stampMs) % MODULUS) + MODULUS) % MODULUS;
}
