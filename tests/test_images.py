import hashlib

import numpy as np
import pytest

from roboicl_core import images as img
from roboicl_core.images import (
    ImageCache,
    ImageShapeError,
    camera_offsets,
    decode_jpeg,
    encode_jpeg,
    jpeg_info,
    mosaic,
    mosaic_size,
)
from roboicl_core.types import Observation
from tests.support import icl_helpers as h


def test_mosaic_joins_cameras_left_to_right_in_spec_order():
    spec = h.bimanual_spec()
    frames = {c.name: np.full((6, 8, 3), k * 40, np.uint8) for k, c in enumerate(spec.cameras)}
    out = mosaic(dict(reversed(list(frames.items()))), spec)  # dict order must not matter
    assert out.shape == (6, 24, 3)
    assert out[0, 0, 0] == 0 and out[0, 8, 0] == 40 and out[0, 16, 0] == 80
    assert camera_offsets(spec) == {"cam_left_wrist": 0, "cam_head": 8, "cam_right_wrist": 16}


def test_native_triptych_and_franka_pair_sizes():
    tri = h.bimanual_spec(640, 480)
    frames = {c.name: np.zeros((480, 640, 3), np.uint8) for c in tri.cameras}
    assert mosaic(frames, tri).shape == (480, 1920, 3)
    assert mosaic_size(tri) == (1920, 480)
    pair = h.franka_spec(640, 480)
    frames = {c.name: np.zeros((480, 640, 3), np.uint8) for c in pair.cameras}
    assert mosaic(frames, pair).shape == (480, 1280, 3)


def test_mosaic_rejects_wrong_size_or_missing_camera_naming_it():
    spec = h.bimanual_spec()
    frames = h.images(spec, 0)
    frames["cam_head"] = np.zeros((6, 9, 3), np.uint8)
    with pytest.raises(ImageShapeError, match="cam_head"):
        mosaic(frames, spec)
    del frames["cam_head"]
    with pytest.raises(ImageShapeError, match="no image for camera 'cam_head'"):
        mosaic(frames, spec)


def test_encode_jpeg_is_444_and_decodes_back():
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (200, 30, 30)
    rgb[:, 32:] = (20, 40, 220)
    data = encode_jpeg(rgb)
    width, height, sampling = jpeg_info(data)
    assert (width, height) == (64, 48)
    assert sampling == ((1, 1), (1, 1), (1, 1))
    back = decode_jpeg(data)
    assert back.shape == rgb.shape
    assert np.abs(back.astype(int) - rgb.astype(int)).mean() < 3
    assert encode_jpeg(rgb) == data  # deterministic


def test_pillow_fallback_is_also_444(monkeypatch):
    monkeypatch.setattr(img, "_CV2_444", False)
    data = encode_jpeg(np.full((16, 16, 3), 128, np.uint8))
    assert jpeg_info(data)[2] == ((1, 1), (1, 1), (1, 1))


def test_cache_keys_by_pixel_content_not_array_identity():
    spec = h.bimanual_spec()
    cache = ImageCache()
    a = h.images(spec, 3)
    b = {k: v.copy() for k, v in a.items()}
    first = cache.encode(a, spec)
    second = cache.encode(b, spec)
    assert second is first and cache.hits == 1 and cache.misses == 1
    assert first.sha256 == hashlib.sha256(first.jpeg).hexdigest()
    assert (first.width, first.height) == (24, 6)
    other = cache.encode(h.images(spec, 4), spec)
    assert other.sha256 != first.sha256


def test_observation_memo_and_same_bytes_for_equal_observations():
    spec = h.bimanual_spec()
    cache = ImageCache()
    obs = h.observation(spec, 5)
    e1 = cache.encode_observation(obs, spec)
    misses = cache.misses
    e2 = cache.encode_observation(obs, spec)
    assert e2 is e1 and cache.misses == misses
    twin = Observation(5, obs.state, {k: v.copy() for k, v in obs.images.items()})
    assert cache.encode_observation(twin, spec).jpeg == e1.jpeg


def test_unrendered_observation_is_refused():
    spec = h.bimanual_spec()
    with pytest.raises(ImageShapeError, match="observe\\(render=True\\)"):
        ImageCache().encode_observation(Observation(3, h.robot_state(spec, 3)), spec)


def test_train_and_live_go_through_one_path():
    spec = h.bimanual_spec()
    frames = {c.name: encode_jpeg(v) for c, v in zip(spec.cameras, h.images(spec, 9).values())}
    cache = ImageCache()
    train = cache.encode_jpegs(frames, spec)
    decoded = {k: decode_jpeg(v) for k, v in frames.items()}
    assert train.jpeg == encode_jpeg(mosaic(decoded, spec))
    assert ImageCache().encode(decoded, spec).jpeg == train.jpeg


def test_cache_is_lru_bounded():
    spec = h.bimanual_spec()
    cache = ImageCache(max_entries=2)
    for seed in range(4):
        cache.encode(h.images(spec, seed), spec)
    assert len(cache) == 2


@pytest.mark.parametrize("widths", [(640, 640, 640), (640, 320), (200,)])
def test_encode_mosaic_is_encode_jpeg_of_the_mosaic_byte_for_byte(widths):
    from dataclasses import replace

    from roboicl_core.images import encode_jpeg, encode_mosaic, mosaic
    from roboicl_core.types import CameraSpec
    from tests.support.toy_arm import TOY_ARM_SPEC

    rng = np.random.default_rng(len(widths))
    spec = replace(TOY_ARM_SPEC, cameras=tuple(CameraSpec(f"c{i}", w, 120) for i, w in enumerate(widths)))
    images = {f"c{i}": rng.integers(0, 256, (120, w, 3), dtype=np.uint8) for i, w in enumerate(widths)}
    images["c0"] = images["c0"][:, ::-1]  # a view, not a contiguous array
    assert encode_mosaic(images, spec) == encode_jpeg(mosaic(images, spec))
