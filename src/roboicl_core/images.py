"""Camera mosaics and the one JPEG path every request image goes through.

TRAIN frames (stored per camera as JPEG) and LIVE frames (raw RGB from the embodiment) are both
joined left to right in ``spec.cameras`` order and encoded by ``encode_jpeg`` at quality 90 with
4:4:4 chroma, so a demonstration frame and a live frame of the same scene follow the same path.

``ImageCache`` keys encoded mosaics by a SHA-256 of the raw pixels, so an unchanged observation
keeps byte-identical JPEG bytes in every request (the provider's prompt cache depends on it), and
memoises by observation identity so a request built from already-seen observations re-hashes
nothing.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .memo import IdentityMemo
from .types import EmbodimentSpec, ImageArray, Observation

JPEG_QUALITY = 90
#: cv2's IMWRITE_JPEG_SAMPLING_FACTOR value for 4:4:4 (no chroma subsampling): 1x1 for Y, Cb, Cr.
SAMPLING_444 = 0x111111


@dataclass(frozen=True)
class EncodedImage:
    """A JPEG and its content address (SHA-256 of the JPEG bytes)."""

    jpeg: bytes = field(repr=False)
    sha256: str
    width: int
    height: int

    @classmethod
    def from_jpeg(cls, jpeg: bytes) -> EncodedImage:
        width, height, _ = jpeg_info(jpeg)
        return cls(jpeg, hashlib.sha256(jpeg).hexdigest(), width, height)


class ImageShapeError(ValueError):
    """A camera image whose shape does not match the embodiment's camera spec."""


def mosaic(images: Mapping[str, ImageArray], spec: EmbodimentSpec) -> ImageArray:
    """Cameras joined left to right in ``spec.cameras`` order (a ``H x sum(W) x 3`` uint8 array).

    The bimanual arms give a 1920x480 triptych (left wrist | head | right wrist), the Franka a
    1280x480 pair; nothing is resized or padded, so a size mismatch is an error, not a repair.
    """
    tiles = _tiles(images, spec)
    return tiles[0] if len(tiles) == 1 else np.concatenate(tiles, axis=1)


def _tiles(images: Mapping[str, ImageArray], spec: EmbodimentSpec) -> list[ImageArray]:
    """The cameras' arrays in mosaic order, each checked against its ``CameraSpec``."""
    tiles = []
    for cam in spec.cameras:
        if cam.name not in images:
            raise ImageShapeError(
                f"observation has no image for camera {cam.name!r} (has {sorted(images)}); "
                f"render every camera in spec.cameras at decision points."
            )
        img = np.asarray(images[cam.name])
        if img.dtype != np.uint8 or img.shape != (cam.height, cam.width, 3):
            raise ImageShapeError(
                f"camera {cam.name!r} gave a {img.dtype} array of shape {img.shape}; the spec "
                f"expects uint8 ({cam.height}, {cam.width}, 3). Render at the CameraSpec size."
            )
        tiles.append(img)
    if not tiles:
        raise ImageShapeError(f"embodiment {spec.name!r} has no cameras; a mosaic needs at least one.")
    heights = {t.shape[0] for t in tiles}
    if len(heights) > 1:
        raise ImageShapeError(
            f"cameras of {spec.name!r} have heights {sorted(heights)}; a left-to-right mosaic needs "
            f"one height. Give every CameraSpec the same height."
        )
    return tiles


def encode_mosaic(images: Mapping[str, ImageArray], spec: EmbodimentSpec, quality: int = JPEG_QUALITY) -> bytes:
    """``encode_jpeg(mosaic(images, spec))``, byte for byte, in one pass over the pixels.

    OpenCV encodes BGR, so each RGB tile is converted straight into its place in one BGR buffer:
    0.12 ms for a 1920x480 triptych, where joining the tiles and then converting the mosaic took
    1.6 ms (two fresh 2.7 MB arrays).
    """
    if not _cv2_supports_444():
        return encode_jpeg(mosaic(images, spec), quality)
    tiles = _tiles(images, spec)
    cv2 = _cv2()
    bgr = np.empty((tiles[0].shape[0], sum(t.shape[1] for t in tiles), 3), np.uint8)
    x = 0
    for tile in tiles:
        place = bgr[:, x:x + tile.shape[1]]
        out = cv2.cvtColor(np.ascontiguousarray(tile), cv2.COLOR_RGB2BGR, dst=place)
        if out.ctypes.data != place.ctypes.data:  # an OpenCV that would not write into the view
            place[...] = out
        x += tile.shape[1]
    return _imencode(bgr, quality)


def camera_offsets(spec: EmbodimentSpec) -> dict[str, int]:
    """Horizontal pixel offset of each camera's tile inside the mosaic."""
    out, x = {}, 0
    for cam in spec.cameras:
        out[cam.name] = x
        x += cam.width
    return out


def mosaic_size(spec: EmbodimentSpec) -> tuple[int, int]:
    """``(width, height)`` of the mosaic."""
    return sum(c.width for c in spec.cameras), max((c.height for c in spec.cameras), default=0)


def _cv2() -> Any:
    import cv2  # imported lazily: ~0.1 s, and only image work needs it

    return cv2


_CV2_444: bool | None = None


def _cv2_supports_444() -> bool:
    """Whether this OpenCV writes 4:4:4 when asked (checked once, by reading the SOF back)."""
    global _CV2_444
    if _CV2_444 is None:
        cv2 = _cv2()
        flag = getattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR", None)
        ok = False
        if flag is not None:
            done, buf = cv2.imencode(
                ".jpg", np.zeros((8, 16, 3), np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90, flag, SAMPLING_444]
            )
            ok = bool(done) and jpeg_info(buf.tobytes())[2] == ((1, 1), (1, 1), (1, 1))
        _CV2_444 = ok
    return _CV2_444


def encode_jpeg(rgb: ImageArray, quality: int = JPEG_QUALITY) -> bytes:
    """Baseline JPEG of an ``HxWx3`` uint8 RGB array, 4:4:4 chroma (no subsampling)."""
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageShapeError(f"encode_jpeg needs an HxWx3 uint8 RGB array, got {rgb.dtype} {rgb.shape}")
    if _cv2_supports_444():
        cv2 = _cv2()
        return _imencode(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), quality)
    # Fallback for OpenCV builds without the sampling flag: Pillow's subsampling=0 is 4:4:4.
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(out, format="JPEG", quality=int(quality), subsampling=0)
    return out.getvalue()


def _imencode(bgr: ImageArray, quality: int) -> bytes:
    cv2 = _cv2()
    done, buf = cv2.imencode(
        ".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR, SAMPLING_444]
    )
    if not done:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    jpeg: bytes = buf.tobytes()
    return jpeg


def decode_jpeg(data: bytes) -> ImageArray:
    """``HxWx3`` uint8 RGB pixels of a JPEG."""
    cv2 = _cv2()
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"not a decodable JPEG ({len(data)} bytes)")
    rgb: ImageArray = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return rgb


def jpeg_info(data: bytes) -> tuple[int, int, tuple[tuple[int, int], ...]]:
    """``(width, height, per-component (h, v) sampling factors)`` read from the JPEG's SOF marker."""
    if data[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG (no SOI marker)")
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ValueError(f"corrupt JPEG marker at byte {i}")
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2, 0xC3):
            seg = data[i + 4 : i + 2 + length]
            height = int.from_bytes(seg[1:3], "big")
            width = int.from_bytes(seg[3:5], "big")
            comps = seg[5]
            factors = tuple(
                (seg[6 + 3 * k + 1] >> 4, seg[6 + 3 * k + 1] & 0x0F) for k in range(comps)
            )
            return width, height, factors
        i += 2 + length
    raise ValueError("JPEG has no SOF marker")


def pixel_key(images: Mapping[str, ImageArray], spec: EmbodimentSpec, quality: int) -> str:
    """SHA-256 content key over the raw pixels of every camera, in mosaic order."""
    h = hashlib.sha256()
    h.update(f"q{quality}".encode())
    for cam in spec.cameras:
        img = np.ascontiguousarray(images[cam.name]) if cam.name in images else None
        if img is None:
            h.update(f"|{cam.name}:missing".encode())
            continue
        h.update(f"|{cam.name}:{img.dtype.str}:{img.shape}".encode())
        h.update(img.data)
    return h.hexdigest()


class ImageCache:
    """Encoded mosaics keyed by the SHA-256 of their raw pixels (LRU-bounded), for TRAIN frames.

    ``encode_observation`` (LIVE frames) memoises by observation identity instead, so building a
    request from observations the cache has already seen costs a dictionary lookup, not a hash of
    megabytes of pixels. This relies on ``Observation`` being a frozen snapshot: its image arrays must not be
    written after the observation is handed out (an embodiment that renders into a reused buffer
    must copy it into the observation).
    """

    def __init__(self, quality: int = JPEG_QUALITY, max_entries: int = 4096) -> None:
        self.quality = int(quality)
        self.max_entries = int(max_entries)
        self._by_content: OrderedDict[str, EncodedImage] = OrderedDict()
        self._by_identity: IdentityMemo[tuple[str, EncodedImage]] = IdentityMemo()
        self._content_hits = self._content_misses = self._live_misses = 0

    def __len__(self) -> int:
        return len(self._by_content)

    def encode(self, images: Mapping[str, ImageArray], spec: EmbodimentSpec) -> EncodedImage:
        """The mosaic of ``images`` as a JPEG, encoded once per distinct pixel content."""
        key = pixel_key(images, spec, self.quality)
        found = self._by_content.get(key)
        if found is not None:
            self._by_content.move_to_end(key)
            self._content_hits += 1
            return found
        self._content_misses += 1
        encoded = self._encode(images, spec)
        self._by_content[key] = encoded
        while len(self._by_content) > self.max_entries:
            self._by_content.popitem(last=False)
        return encoded

    def _encode(self, images: Mapping[str, ImageArray], spec: EmbodimentSpec) -> EncodedImage:
        jpeg = encode_mosaic(images, spec, self.quality)
        width, height = mosaic_size(spec)
        return EncodedImage(jpeg, hashlib.sha256(jpeg).hexdigest(), width, height)

    def encode_observation(self, observation: Observation, spec: EmbodimentSpec) -> EncodedImage:
        """The mosaic of ``observation.images`` as a JPEG, memoised on the observation object itself."""
        name, encoded = self._by_identity.get(observation, lambda: (spec.name, self._encode_live(observation, spec)))
        if name != spec.name:  # the same observation under another embodiment's cameras: not memoised
            return self._encode_live(observation, spec)
        return encoded

    def _encode_live(self, observation: Observation, spec: EmbodimentSpec) -> EncodedImage:
        if not observation.images:
            raise ImageShapeError(
                f"observation at step {observation.step} was taken without rendering; decision "
                f"points need observe(render=True)."
            )
        # A LIVE frame is encoded without the content lookup: hashing its 2.7 MB of pixels cost as
        # much as half an encode, and no LIVE frame of a measured episode ever matched another's.
        self._live_misses += 1
        return self._encode(observation.images, spec)

    @property
    def hits(self) -> int:
        """Encodes saved: by pixel content (TRAIN) or by observation identity (LIVE)."""
        return self._content_hits + self._by_identity.hits

    @property
    def misses(self) -> int:
        """Mosaics encoded."""
        return self._content_misses + self._live_misses

    def encode_jpegs(self, frames: Mapping[str, bytes], spec: EmbodimentSpec) -> EncodedImage:
        """The TRAIN path: decode stored per-camera JPEGs, then mosaic and encode exactly like LIVE."""
        return self.encode({name: decode_jpeg(data) for name, data in frames.items()}, spec)


__all__ = [
    "JPEG_QUALITY",
    "EncodedImage",
    "ImageCache",
    "ImageShapeError",
    "camera_offsets",
    "decode_jpeg",
    "encode_jpeg",
    "encode_mosaic",
    "jpeg_info",
    "mosaic",
    "mosaic_size",
    "pixel_key",
]
