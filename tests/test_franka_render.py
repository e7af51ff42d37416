"""The franka render path: culled, two-context renders stay byte-identical to robosuite's own renders."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from roboicl_franka import scene
from roboicl_franka.tasks import TASKS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def franka():
    from roboicl_franka.embodiment import FrankaEmbodiment

    emb = FrankaEmbodiment()
    yield emb
    emb.close()


def _reference(env, camera: str, width: int, height: int) -> np.ndarray:
    """robosuite's own render of the whole scene (no culling, one context), right way up."""
    env.sim._render_context_offscreen.gl_ctx.make_current()
    return np.ascontiguousarray(env.sim.render(width=width, height=height, camera_name=camera)[::-1])


def _poses(emb, count: int, seed: int):
    """The reset posture, then random arm postures within 0.6 rad of it."""
    home = emb.joint_state()["arm"].copy()
    rng = np.random.default_rng(seed)
    yield
    for _ in range(count):
        emb.env.sim.data.qpos[emb._qadr] = home + rng.uniform(-0.6, 0.6, home.shape)
        emb.env.sim.forward()
        yield


@pytest.mark.parametrize("name", ["lift", "pick_place_can", "door"])
def test_frames_are_byte_identical_to_robosuite_renders(franka, name):
    franka.reset(TASKS[name].spec, 0, 0)
    env = franka.env
    views = scene._views(env)
    assert views.worker is not None  # MUJOCO_GL=egl (conftest): the second view renders on the worker
    culled = 0
    for _ in _poses(franka, 4, seed=len(name)):
        images = franka.observe(render=True).images
        for cam in franka.spec.cameras:
            assert np.array_equal(images[cam.name], _reference(env, cam.name, cam.width, cam.height))
        culled += int(views._outside(views.ctx.scn, 640 / 480).sum())  # ctx.scn: the wrist, last
    assert culled > 0  # the culling did run on these frames


def test_a_single_view_and_an_odd_size_match_too(franka):
    franka.reset(TASKS["stack"].spec, 1, 0)
    env = franka.env
    for cam, w, h in ((scene.WRIST_CAMERA, 320, 240), (scene.THIRD_PERSON_CAMERA, 200, 300)):
        assert np.array_equal(scene.render(env, cam, w, h), _reference(env, cam, w, h))
    both = scene.render_views(env, [(scene.WRIST_CAMERA, 160, 120), (scene.THIRD_PERSON_CAMERA, 160, 120)])
    assert np.array_equal(both[1], _reference(env, scene.THIRD_PERSON_CAMERA, 160, 120))


def test_views_one_after_the_other_match_too(monkeypatch):
    from roboicl_franka.embodiment import FrankaEmbodiment

    monkeypatch.setenv("ROBOICL_CPUS_PER_EPISODE", "1")  # two episodes on two cores: no second context
    emb = FrankaEmbodiment()
    try:
        emb.reset(TASKS["nut_assembly_square"].spec, 0, 0)
        assert scene._views(emb.env).worker is None
        for _ in _poses(emb, 2, seed=3):
            images = emb.observe(render=True).images
            for cam in emb.spec.cameras:
                assert np.array_equal(images[cam.name],
                                      _reference(emb.env, cam.name, cam.width, cam.height))
    finally:
        emb.close()


def test_mesh_bounding_boxes_hold_every_vertex(franka):
    """Culling trusts geom_aabb (centre, half sizes in the geom frame) to bound a mesh's vertices."""
    franka.reset(TASKS["lift"].spec, 0, 0)
    m = franka.env.sim.model._model
    meshes = np.flatnonzero(m.geom_type == 7)  # mjGEOM_MESH
    assert len(meshes) > 50
    for g in meshes:
        first, count = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
        verts = m.mesh_vert[first:first + count].astype(float)
        excess = np.abs(verts - m.geom_aabb[g, :3]) - m.geom_aabb[g, 3:]
        assert excess.max() < 1e-6  # float32 rounding only; the cull margin is 1 mm


def test_release_frees_the_worker_context_and_thread(franka):
    franka.reset(TASKS["lift"].spec, 0, 0)
    views = scene._views(franka.env)
    worker_threads = [t for t in threading.enumerate() if t.name.startswith("roboicl-render")]
    assert worker_threads
    franka.reset(TASKS["door"].spec, 0, 0)  # a task switch releases the lift scene
    assert views.worker is None and views.pool is None
    for t in worker_threads:
        t.join(timeout=5)
        assert not t.is_alive()
    obs = franka.observe(render=True)
    assert all(scene.frame_problem(img) is None for img in obs.images.values())
