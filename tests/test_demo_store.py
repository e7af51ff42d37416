"""Our HDF5 demonstration store: round trip, integrity, clear errors, store -> TRAIN bundle -> request,
and real demonstrations recorded on the MuJoCo toy arm."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from roboicl_core.demo_store import (
    SOURCES,
    DemoIntegrityError,
    DemoStore,
    DemoStoreError,
    HDF5DemoSource,
    ensure_demonstrations,
    record_demonstration,
)
from roboicl_core.demos import build_train_bundle
from roboicl_core.geometry import accumulate_pose
from roboicl_core.grammar import ImagePart, ToolCall, UserMessage
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import RequestBuilder
from roboicl_core.types import ArmCommand
from tests.support import REPO
from tests.support import icl_helpers as h

H, J = 5, 3


def demo(spec, n=40, k=0):
    """A demonstration with 6-decimal rows (so TRAIN rows equal them exactly) and absolute targets."""
    traj = h.trajectory(spec, n, source_id=f"store-demo-{k}", seed=k)
    traj.actions = np.round(traj.actions, 6)
    traj.targets = [
        {
            arm.name: ArmCommand(
                accumulate_pose(traj.states[f].arms[arm.name].ee_pose, row[spec.arm_slice(a)][:6]),
                float(row[spec.arm_slice(a)][6]),
            )
            for a, arm in enumerate(spec.arms)
        }
        for f, row in enumerate(traj.actions)
    ]
    traj.meta = {"recorder": "synthetic", "k": k}
    return traj


def assert_same(a, b, spec):
    assert (a.source_id, a.task, a.embodiment, a.layout, a.seed, a.success, a.meta) == (
        b.source_id, b.task, b.embodiment, b.layout, b.seed, b.success, b.meta)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert len(a.states) == len(b.states)
    for sa, sb in zip(a.states, b.states):
        for arm in spec.arm_names:
            np.testing.assert_array_equal(sa.arms[arm].joints, sb.arms[arm].joints)
            np.testing.assert_array_equal(sa.arms[arm].ee_pose, sb.arms[arm].ee_pose)
            assert sa.arms[arm].gripper == sb.arms[arm].gripper
    for ta, tb in zip(a.targets, b.targets):
        for arm in spec.arm_names:
            np.testing.assert_array_equal(ta[arm].pose, tb[arm].pose)
            assert ta[arm].gripper == tb[arm].gripper
    assert a.frames.keys() == b.frames.keys()
    for cam in a.frames:
        assert [bytes(x) for x in a.frames[cam]] == [bytes(x) for x in b.frames[cam]]
    assert a.calibration.keys() == b.calibration.keys()
    for cam, ca in a.calibration.items():
        cb = b.calibration[cam]
        assert (ca.camera, ca.width, ca.height) == (cb.camera, cb.width, cb.height)
        np.testing.assert_array_equal(ca.intrinsics, cb.intrinsics)
        np.testing.assert_array_equal(ca.camera_to_world, cb.camera_to_world)


# ---- round trip and integrity -------------------------------------------------------------------


@pytest.mark.parametrize("make_spec", [h.franka_spec, h.bimanual_spec])
def test_round_trip_keeps_every_array_frame_and_calibration(tmp_path, make_spec):
    spec = make_spec()
    trajs = [demo(spec, 30, k) for k in range(2)]
    store = DemoStore(tmp_path)
    digests = [store.append(t, spec, provenance={"git": "abc"}) for t in trajs]
    assert len(set(digests)) == 2 and store.count(spec.name, "put_bottles") == 2
    loaded = store.load(spec.name, "put_bottles", spec)
    assert len(loaded) == 2
    for original, back in zip(trajs, loaded):
        assert_same(original, back, spec)
    with h5py.File(store.path(spec.name, "put_bottles"), "r") as f:
        assert f["data"].attrs["total"] == 2 * 29
        assert json.loads(f["data/demo_1"].attrs["provenance"]) == {"git": "abc"}
        assert f["data/demo_0"].attrs["content_sha256"] == digests[0]


def test_tampered_action_is_refused_with_the_fix(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    with h5py.File(store.path(spec.name, "put_bottles"), "a") as f:
        f["data/demo_0/actions"][3, 1] += 1e-4
    with pytest.raises(DemoIntegrityError, match=r"demo_0 fails its content hash.*record again"):
        store.load(spec.name, "put_bottles", spec)


def test_tampered_frame_is_refused(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    with h5py.File(store.path(spec.name, "put_bottles"), "a") as f:
        ds = f["data/demo_0/obs/agentview_jpeg"]
        jpeg = ds[2].copy()
        jpeg[-3] ^= 0xFF
        ds[2] = jpeg
    with pytest.raises(DemoIntegrityError):
        store.load(spec.name, "put_bottles", spec)


@pytest.mark.parametrize("attr,value", [("layout", 99), ("success", False), ("calibration", "{}")])
def test_tampered_attribute_is_refused(tmp_path, attr, value):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    assert len(store.load(spec.name, "put_bottles", spec)) == 1
    with h5py.File(store.path(spec.name, "put_bottles"), "a") as f:
        f["data/demo_0"].attrs[attr] = value
    with pytest.raises(DemoIntegrityError):
        store.load(spec.name, "put_bottles", spec)


def test_missing_store_names_the_record_command(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path / "nowhere")
    assert store.count(spec.name, "put_bottles") == 0
    command = r"python -m roboicl_core record embodiment=toy_franka task=put_bottles episodes=N"
    with pytest.raises(DemoStoreError, match=command):
        store.load(spec.name, "put_bottles", spec)


def test_too_few_demonstrations_names_the_count(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    with pytest.raises(DemoStoreError, match=r"holds 1 demonstrations, 3 requested.*episodes=3"):
        store.load(spec.name, "put_bottles", spec, count=3)


def test_hdf5_source_is_registered_and_reads_the_store(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    for k in range(2):
        store.append(demo(spec, 20, k), spec)
    source = SOURCES["hdf5"](root=str(tmp_path), embodiment=spec.name, task="put_bottles", spec=spec, count=1)
    assert isinstance(source, HDF5DemoSource) and source.name == "hdf5"
    assert [t.source_id for t in source.trajectories()] == ["store-demo-0"]
    assert {"hdf5", "robomimic", "lerobot"} <= set(SOURCES)


# ---- store -> TRAIN bundle -> request ------------------------------------------------------------


@pytest.fixture(scope="module")
def stored_three(tmp_path_factory):
    spec = h.franka_spec()
    store = DemoStore(tmp_path_factory.mktemp("store"))
    for k in range(3):
        store.append(demo(spec, 40, k), spec)
    return spec, store


@pytest.mark.parametrize("shots", [1, 3])
def test_stored_demonstrations_become_the_train_prefix(stored_three, shots):
    spec, store = stored_three
    trajs = store.load(spec.name, "put_bottles", spec, count=shots)
    bundle = build_train_bundle(trajs, spec, H, J)
    task = h.toy_task(spec, 100)
    builder = RequestBuilder(spec, task, H, train=bundle, runtime_calibration=h.calibration(),
                             selector=SELECTORS["anchored"](), slots=5, max_steps=100)
    request = builder.build([], h.observation(spec, 0))
    prefix = request.messages[: request.prefix_length]
    train_images = [p for m in prefix if isinstance(m, UserMessage) for p in m.parts
                    if isinstance(p, ImagePart)]
    assert len(train_images) == 2 * shots * J == bundle.image_count
    assert request.image_count == 2 * shots * J + 1  # + the current LIVE observation

    calls = [m for m in prefix if isinstance(m, ToolCall)]
    assert len(calls) == shots * J
    by_source = {t.source_id: t for t in trajs}
    blocks = {b.call_id: (e.source_id, b.start) for e in bundle.episodes for b in e.blocks}
    for call in calls:
        source_id, start = blocks[call.call_id]
        rows = json.loads(call.arguments)["actions"]
        assert rows == by_source[source_id].actions[start : start + H].tolist()


# ---- real demonstrations on the MuJoCo toy arm ---------------------------------------------------


def FailingLayoutArm(bad_layouts):
    """The toy arm whose expert asks for an impossible 1 m jump on some layouts: the executor's
    continuity guard refuses it, so those recordings end unsuccessful after one frame."""
    from tests.support.toy_arm import ToyArm

    class Arm(ToyArm):
        def reset(self, task, layout, seed):
            self.layout = layout
            return super().reset(task, layout, seed)

        def expert(self):
            arm, inner = self, super().expert()

            class Expert:
                def reset(self):
                    inner.reset()

                def plan(self, horizon):
                    rows = inner.plan(horizon)
                    if arm.layout in bad_layouts:
                        rows[:, 0] = 1.0
                    return rows

            return Expert()

    return Arm()


def test_recorded_toy_arm_demonstrations_round_trip_into_a_bundle(tmp_path):
    from tests.support.toy_arm import REACH_TASK, ToyArm

    arm = ToyArm()
    try:
        traj = record_demonstration(arm, REACH_TASK, layout=REACH_TASK.demo_layout(0), seed=0)
    finally:
        arm.close()
    assert traj.success and traj.num_frames >= 5
    traj.check(arm.spec)
    # The recorder's targets are the executor's accumulated commands (float32, as dispatched).
    first = accumulate_pose(traj.states[0].arms["arm"].ee_pose, traj.actions[0, :6])
    np.testing.assert_allclose(traj.targets[0]["arm"].pose, first, atol=1e-6)

    store = DemoStore(tmp_path)
    store.append(traj, arm.spec, provenance={"recorded_by": "test"})
    made = []
    layout = REACH_TASK.demo_layout

    def factory():
        made.append(FailingLayoutArm(bad_layouts={layout(1), layout(3), layout(4)}))
        return made[-1]

    # One stored, two wanted: layout 1 fails, so layout 2 is recorded; the simulator is closed.
    ensure_demonstrations(store, factory, REACH_TASK, count=2, progress=False)
    assert store.count("toy_arm", "reach") == 2 and len(made) == 1 and made[0]._renderer is None
    ensure_demonstrations(store, factory, REACH_TASK, count=2, progress=False)
    assert len(made) == 1  # already stored: no simulator is built
    # Asking for more continues after the last stored layout instead of recording layout 2 again.
    ensure_demonstrations(store, factory, REACH_TASK, count=3, progress=False)

    loaded = store.load("toy_arm", "reach", arm.spec)
    assert_same(traj, loaded[0], arm.spec)
    assert [t.layout for t in loaded[:2]] == [layout(0), layout(2)] and loaded[2].layout > layout(4)
    assert len({t.source_id for t in loaded}) == 3
    assert all(t.success and t.frames["front"] for t in loaded)

    horizon = 2
    shortest = min(t.num_frames for t in loaded)
    bundle = build_train_bundle(loaded, arm.spec, horizon, 2)
    assert bundle.shots == 3 and len(bundle.blocks) == 6 and shortest >= 2 * horizon + 1
    for episode, t in zip(bundle.episodes, loaded):
        assert episode.starts[0] == 0 and episode.starts[-1] == t.num_frames - 1 - horizon
        assert episode.calibration is not None and episode.calibration.camera == "front"


# --------------------------------------------------------------------------------------------------
# Crash safety, damage, concurrency
# --------------------------------------------------------------------------------------------------


def test_an_append_that_dies_midway_leaves_the_stored_demonstrations_intact(tmp_path, monkeypatch):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20, 0), spec)
    path = store.path(spec.name, "put_bottles")
    before = path.read_bytes()

    def dies(h5py_mod, target, *args):
        with h5py_mod.File(target, "a") as f:
            f.require_group("data").create_group("demo_1").create_dataset("actions", data=np.zeros(3))
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(DemoStore, "_write_demo", staticmethod(dies))
    with pytest.raises(KeyboardInterrupt):
        store.append(demo(spec, 20, 1), spec)
    assert path.read_bytes() == before and not list(path.parent.glob("*.tmp-*"))
    monkeypatch.undo()
    assert len(store.load(spec.name, "put_bottles", spec)) == 1
    store.append(demo(spec, 20, 1), spec)
    assert [t.source_id for t in store.load(spec.name, "put_bottles", spec)] == ["store-demo-0", "store-demo-1"]


def test_a_sigkill_during_appends_never_breaks_the_store(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    script = f"""
import numpy as np
from tests.support import REPO, icl_helpers as h
from roboicl_core.demo_store import DemoStore
spec = h.franka_spec(width=320, height=240)
store = DemoStore({str(tmp_path)!r})
for k in range(1000):
    t = h.trajectory(spec, 60, source_id=f"kill-{{k}}", seed=k)
    store.append(t, spec)
    print(k, flush=True)
"""
    spec = h.franka_spec(width=320, height=240)
    store = DemoStore(tmp_path)
    rng = np.random.default_rng(0)
    for kill in range(5):
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO)
        assert proc.stdout.readline()  # at least one append finished: the file exists
        time.sleep(float(rng.uniform(0.0, 0.3)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        stored = store.load(spec.name, "put_bottles", spec)  # opens, every hash checks
        assert len(stored) == store.count(spec.name, "put_bottles") >= kill + 1


def test_a_damaged_file_is_reported_with_its_path_and_the_fix(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    path = store.path(spec.name, "put_bottles")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # truncated by a crash elsewhere
    for call in (lambda: store.count(spec.name, "put_bottles"), lambda: store.load(spec.name, "put_bottles", spec),
                 lambda: store.append(demo(spec, 20, 1), spec)):
        with pytest.raises(DemoStoreError, match=rf"{path}.*damaged.*rm '{path}'"):
            call()


def test_a_deleted_demonstration_does_not_make_the_next_name_collide(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    for k in range(3):
        store.append(demo(spec, 20, k), spec)
    with h5py.File(store.path(spec.name, "put_bottles"), "a") as f:
        del f["data/demo_1"]
    store.append(demo(spec, 20, 3), spec)
    with h5py.File(store.path(spec.name, "put_bottles"), "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_2", "demo_3"]
    assert [t.source_id for t in store.load(spec.name, "put_bottles", spec)] == [
        "store-demo-0", "store-demo-2", "store-demo-3"]


def test_concurrent_appends_take_turns(tmp_path):
    import threading

    spec = h.franka_spec()
    errors = []

    def worker(k):
        try:
            DemoStore(tmp_path).append(demo(spec, 20, k), spec)
        except Exception as exc:  # pragma: no cover - the assertion below reports it
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    stored = DemoStore(tmp_path).load(spec.name, "put_bottles", spec)
    assert sorted(t.source_id for t in stored) == [f"store-demo-{k}" for k in range(4)]


def test_an_unwritable_store_is_one_clear_error(tmp_path):
    spec = h.franka_spec()
    blocker = tmp_path / "store"
    blocker.write_text("a file where the store directory should be")
    with pytest.raises(DemoStoreError, match="writable directory"):
        DemoStore(blocker).append(demo(spec, 20), spec)


def test_repair_keeps_the_good_demonstrations_and_drops_the_damaged_ones(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    for k in range(3):
        store.append(demo(spec, 20, k), spec)
    path = store.path(spec.name, "put_bottles")
    with h5py.File(path, "a") as f:
        f["data/demo_1/actions"][0, 0] += 1e-3  # flipped bytes
        del f["data/demo_2/obs/agentview_jpeg"]  # a deleted dataset
    with pytest.raises(DemoIntegrityError, match=r"\+repair=true"):
        store.load(spec.name, "put_bottles", spec)
    assert store.repair(spec.name, "put_bottles") == (["demo_0"], ["demo_1", "demo_2"])
    assert [t.source_id for t in store.load(spec.name, "put_bottles", spec)] == ["store-demo-0"]
    store.append(demo(spec, 20, 3), spec)  # the store appends as before, past the highest kept name
    with h5py.File(path, "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
        assert f["data"].attrs["total"] == sum(f["data"][k].attrs["num_samples"] for k in f["data"])
        assert "env_args" in f["data"].attrs
    assert store.repair(spec.name, "put_bottles") == (["demo_0", "demo_1"], [])  # idempotent
    assert [t.source_id for t in store.load(spec.name, "put_bottles", spec)] == ["store-demo-0", "store-demo-3"]


def test_repair_moves_an_unreadable_file_aside_so_the_next_run_records_again(tmp_path):
    spec = h.franka_spec()
    store = DemoStore(tmp_path)
    store.append(demo(spec, 20), spec)
    path = store.path(spec.name, "put_bottles")
    path.write_bytes(path.read_bytes()[:100])
    assert store.repair(spec.name, "put_bottles") == ([], ["(whole file)"])
    assert not path.exists() and path.with_name(path.name + ".damaged").exists()
    assert store.count(spec.name, "put_bottles") == 0
