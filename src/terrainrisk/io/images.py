"""Camera images from bags: ``CompressedImage`` kept byte-for-byte, raw ``Image`` written losslessly.

``encode_image(msg, msgtype, source)`` returns an ``EncodedImage`` (bytes ready to write, file
extension, size, source encoding). JPEG and PNG payloads of ``sensor_msgs/CompressedImage`` are kept
exactly as recorded (no re-encoding; the size is read from the JPEG/PNG header). Raw
``sensor_msgs/Image`` in rgb8, bgr8, rgba8, bgra8, mono8, mono16 (and 8UC1/8UC3/16UC1) or a
Bayer pattern (demosaiced by OpenCV) becomes a PNG.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from terrainrisk.core.errors import InputError

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
IMAGE_TYPES = (COMPRESSED, RAW)

# raw encodings -> (numpy dtype, channels, cv2 conversion to BGR/gray or None)
RAW_ENCODINGS: dict[str, tuple[str, int, int | None]] = {
    "rgb8": ("u1", 3, cv2.COLOR_RGB2BGR),
    "bgr8": ("u1", 3, None),
    "rgba8": ("u1", 4, cv2.COLOR_RGBA2BGR),
    "bgra8": ("u1", 4, cv2.COLOR_BGRA2BGR),
    "mono8": ("u1", 1, None),
    "8UC1": ("u1", 1, None),
    "8UC3": ("u1", 3, None),
    "mono16": ("u2", 1, None),
    "16UC1": ("u2", 1, None),
}
# ROS names a Bayer pattern by its first two rows, OpenCV by the second row's pixels from column 1,
# so ROS "rggb" is OpenCV "BayerBG" (cv_bridge's table).
_BAYER_CV = {
    "rggb": cv2.COLOR_BayerBG2BGR,
    "bggr": cv2.COLOR_BayerRG2BGR,
    "gbrg": cv2.COLOR_BayerGR2BGR,
    "grbg": cv2.COLOR_BayerGB2BGR,
}
for _pattern, _code in _BAYER_CV.items():
    RAW_ENCODINGS[f"bayer_{_pattern}8"] = ("u1", 1, _code)
    RAW_ENCODINGS[f"bayer_{_pattern}16"] = ("u2", 1, _code)


@dataclass
class EncodedImage:
    """An image ready to write: payload bytes, file extension and what the source said."""

    data: bytes
    ext: str  # "jpg" or "png"
    width: int
    height: int
    encoding: str  # the source's format / encoding


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF marker, or None when not found (markers, not pixels)."""
    if data[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(data)
    while i + 9 < n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(w), int(h)
        i += 2 + length
    return None


def png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, or None if not a PNG."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", data[16:24])
    return int(w), int(h)


def encode_compressed(msg, source: str = "image") -> EncodedImage:
    """A sensor_msgs/CompressedImage: JPEG or PNG bytes kept as recorded."""
    data = bytes(memoryview(msg.data))
    fmt = str(msg.format or "")
    if (size := jpeg_size(data)) is not None:
        return EncodedImage(data, "jpg", size[0], size[1], fmt or "jpeg")
    if (size := png_size(data)) is not None:
        return EncodedImage(data, "png", size[0], size[1], fmt or "png")
    if data[:2] == b"\xff\xd8":  # a JPEG whose SOF we could not find: let OpenCV read the size
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is not None:
            return EncodedImage(data, "jpg", img.shape[1], img.shape[0], fmt or "jpeg")
    raise InputError(
        f"{source}: CompressedImage format '{fmt}' ({len(data)} bytes starting {data[:4].hex()}) is not "
        "supported; expected JPEG or PNG data"
    )


def raw_to_array(msg, source: str = "image") -> np.ndarray:
    """A sensor_msgs/Image as an OpenCV array: BGR (H, W, 3) uint8/uint16 or gray (H, W)."""
    enc = str(msg.encoding)
    if enc not in RAW_ENCODINGS:
        raise InputError(
            f"{source}: image encoding '{enc}' is not supported; expected one of {', '.join(RAW_ENCODINGS)}"
        )
    dt, ch, conv = RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<")
    row = w * ch * dtype.itemsize
    buf = np.frombuffer(memoryview(msg.data), np.uint8)
    if step < row or len(buf) < step * (h - 1) + row:
        raise InputError(
            f"{source}: {enc} image {w}x{h} needs {row} bytes a row; got step {step}, {len(buf)} bytes"
        )
    rows = (
        np.lib.stride_tricks.as_strided(buf, (h, row), (step, 1)) if h else buf[:0].reshape(0, row)
    )
    img = np.ascontiguousarray(rows).view(dtype).astype(dtype.newbyteorder("="))
    img = img.reshape(h, w, ch) if ch > 1 else img.reshape(h, w)
    if conv is not None:
        img = cv2.cvtColor(img, conv)
    return img


def encode_raw(msg, source: str = "image", png_compression: int = 1) -> EncodedImage:
    """A sensor_msgs/Image written losslessly as PNG (low zlib level: fast, still lossless)."""
    img = raw_to_array(msg, source)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)])
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported arrays
        raise InputError(f"{source}: OpenCV could not encode a {msg.encoding} image as PNG")
    return EncodedImage(buf.tobytes(), "png", int(msg.width), int(msg.height), str(msg.encoding))


def encode_image(
    msg, msgtype: str, source: str = "image", png_compression: int = 1
) -> EncodedImage:
    """Either kind of image message to bytes ready to write."""
    if msgtype == COMPRESSED:
        return encode_compressed(msg, source)
    if msgtype == RAW:
        return encode_raw(msg, source, png_compression)
    raise InputError(
        f"{source}: message type {msgtype} is not an image; expected {' or '.join(IMAGE_TYPES)}"
    )


def read_image(path) -> np.ndarray:
    """Read an extracted image (JPEG/PNG) as OpenCV does (BGR or gray, any depth)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"image {path} cannot be read")
    return img


class FrameSelector:
    """Online choice of camera frames: every n-th, at least ``min_interval_s`` apart, or every
    ``min_distance_m`` travelled (distance from an odometry track interpolated at the stamps).

    A frame is kept when the interval/distance since the last kept frame reaches the threshold
    less ``tolerance`` of it (so a 10 Hz stream with jitter thinned to 0.2 s keeps every 2nd).
    """

    MODES = ("every", "time", "distance")

    def __init__(
        self,
        mode: str = "time",
        every: int = 1,
        min_interval_s: float = 0.2,
        min_distance_m: float = 1.0,
        track_stamps_ns: np.ndarray | None = None,
        track_pos: np.ndarray | None = None,
        tolerance: float = 0.1,
    ) -> None:
        if mode not in self.MODES:
            raise InputError(
                f"frame selection mode '{mode}' unknown; expected one of {', '.join(self.MODES)}"
            )
        self.mode, self.every = mode, max(1, int(every))
        self.min_interval_ns = int(round(min_interval_s * 1e9 * (1 - tolerance)))
        self.min_distance = float(min_distance_m) * (1 - tolerance)
        self._n, self._last_t, self._last_d = 0, None, None
        if mode == "distance":
            if track_stamps_ns is None or len(track_stamps_ns) < 2:
                raise InputError(
                    "frame selection by distance needs an odometry track with at least 2 poses"
                )
            steps = np.linalg.norm(np.diff(np.asarray(track_pos, float), axis=0), axis=1)
            self._track_t = (
                np.asarray(track_stamps_ns, np.int64) - int(track_stamps_ns[0])
            ).astype(float)
            self._track_t0 = int(track_stamps_ns[0])
            self._track_d = np.concatenate([[0.0], np.cumsum(steps)])

    def distance_at(self, stamp_ns: int) -> float:
        return float(np.interp(float(stamp_ns - self._track_t0), self._track_t, self._track_d))

    def offer(self, stamp_ns: int) -> bool:
        """Whether the frame of ``stamp_ns`` (offered in recording order) is kept."""
        n, self._n = self._n, self._n + 1
        if self.mode == "every":
            return n % self.every == 0
        if self.mode == "time":
            if self._last_t is None or stamp_ns - self._last_t >= self.min_interval_ns:
                self._last_t = stamp_ns
                return True
            return False
        d = self.distance_at(stamp_ns)
        if self._last_d is None or d - self._last_d >= self.min_distance:
            self._last_d = d
            return True
        return False
