"""Export to robomimic HDF5 and LeRobot v3.0, read back by our importers and by pyarrow/h5py."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from roboicl_core.demo_import import LeRobotSource, RobomimicSource
from roboicl_core.export import ExportError, export_lerobot, export_robomimic, robomimic_arms
from roboicl_core.images import decode_jpeg
from tests.support import icl_helpers as h

SPECS = {"one arm": h.franka_spec(width=64, height=48), "two arms": h.bimanual_spec(width=64, height=48)}


def _demos(spec, count=2):
    return [h.trajectory(spec, 12 + 3 * k, source_id=f"export-{k}", seed=k) for k in range(count)]


def _same(original, back, spec, pixel_tolerance):
    assert len(back) == len(original)
    for a, b in zip(original, back):
        assert b.num_frames == a.num_frames
        np.testing.assert_allclose(np.asarray(b.actions), np.asarray(a.actions), atol=1e-6)
        for sa, sb in zip(a.states, b.states):
            for arm in spec.arm_names:
                np.testing.assert_allclose(sb.arms[arm].ee_pose, sa.arms[arm].ee_pose, atol=1e-9)
                np.testing.assert_allclose(sb.arms[arm].joints, sa.arms[arm].joints, atol=1e-9)
        for cam in spec.camera_names:
            diff = [np.abs(decode_jpeg(x).astype(int) - decode_jpeg(y).astype(int)).mean()
                    for x, y in zip(a.frames[cam], b.frames[cam])]
            assert max(diff) < pixel_tolerance, (cam, max(diff))


@pytest.mark.parametrize("arms", SPECS)
def test_robomimic_export_reads_back_to_the_same_rows_and_frames(tmp_path, arms):
    spec = SPECS[arms]
    demos = _demos(spec)
    path = export_robomimic(demos, spec, tmp_path / "demos.hdf5")
    _same(demos, list(RobomimicSource(str(path), spec, arms=robomimic_arms(spec)).trajectories()), spec, 3.0)
    with h5py.File(path, "r") as f:  # robomimic's documented layout
        env_args = json.loads(f["data"].attrs["env_args"])
        assert {"env_name", "type", "env_kwargs"} <= set(env_args) and env_args["type"] == 1
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
        assert f["data"].attrs["total"] == sum(d.num_frames - 1 for d in demos)
        g = f["data/demo_1"]
        n = g.attrs["num_samples"]
        assert n == demos[1].num_frames - 1 and g["actions"].shape == (n, spec.action_dim)
        assert g["rewards"].shape == (n,) and g["dones"][-1] == 1 and g["dones"][:-1].sum() == 0
        cam = spec.camera_names[0]
        assert g[f"obs/{cam}_image"].shape == (n, 48, 64, 3) and g[f"next_obs/{cam}_image"].dtype == np.uint8
        # The stored pixels are the demonstration's (upside down, as robosuite stores them).
        np.testing.assert_array_equal(g[f"obs/{cam}_image"][0], decode_jpeg(demos[1].frames[cam][0])[::-1])
        np.testing.assert_allclose(g["next_obs/robot0_eef_pos"][0], demos[1].states[1].arms[spec.arm_names[0]].ee_pose[:3])
        assert [x.decode() for x in f["mask/train"][()]] == ["demo_0"] and [x.decode() for x in f["mask/valid"][()]] == ["demo_1"]


@pytest.mark.parametrize("arms", SPECS)
def test_lerobot_v3_export_reads_back_to_the_same_rows_and_frames(tmp_path, arms):
    spec = SPECS[arms]
    demos = _demos(spec)
    out = export_lerobot(demos, spec, tmp_path / "dataset", instruction="lift the cube")
    _same(demos, list(LeRobotSource(str(out), spec).trajectories()), spec, 12.0)  # lossy video


def test_lerobot_export_opens_with_pyarrow_as_the_v3_documentation_describes(tmp_path):
    import pyarrow.parquet as pq

    spec = SPECS["two arms"]
    demos = _demos(spec, 3)
    out = export_lerobot(demos, spec, tmp_path / "dataset", instruction="build a tower")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == spec.control_hz
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(d.num_frames for d in demos)
    data = pq.read_table(out / info["data_path"].format(chunk_index=0, file_index=0))
    for key in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert key in data.column_names and key in info["features"]
    assert len(data["action"][0].as_py()) == info["features"]["action"]["shape"][0] == spec.action_dim
    episodes = pq.read_table(next((out / "meta" / "episodes").glob("chunk-*/file-*.parquet"))).to_pylist()
    assert [e["length"] for e in episodes] == [d.num_frames for d in demos]
    assert episodes[1]["dataset_from_index"] == episodes[0]["dataset_to_index"] == demos[0].num_frames
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "build a tower"}] and episodes[0]["tasks"] == ["build a tower"]
    for cam in spec.cameras:
        key = f"observation.images.{cam.name}"
        assert info["features"][key]["dtype"] == "video" and info["features"][key]["shape"] == [48, 64, 3]
        video = out / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
        assert video.stat().st_size > 0
        assert episodes[2][f"videos/{key}/from_timestamp"] == pytest.approx(
            (demos[0].num_frames + demos[1].num_frames) / spec.control_hz)


def test_an_existing_export_is_not_overwritten_unless_asked(tmp_path):
    spec = SPECS["one arm"]
    export_robomimic(_demos(spec, 1), spec, tmp_path / "d.hdf5")
    with pytest.raises(ExportError, match="export.overwrite=true"):
        export_robomimic(_demos(spec, 1), spec, tmp_path / "d.hdf5")
    export_robomimic(_demos(spec, 1), spec, tmp_path / "d.hdf5", overwrite=True)
    with pytest.raises(ExportError, match="record some first"):
        export_lerobot([], spec, tmp_path / "empty")


def _train_rows(run_dir):
    """The act rows of every TRAIN window in the first request of each episode."""
    out = []
    for req in sorted(run_dir.glob("episodes/*/requests/0000.json")):
        doc = json.loads(req.read_text())
        for m in doc["messages"]:
            if m.get("type") == "tool_call" and m.get("call_id", "").startswith("train"):
                out.append(json.loads(m["arguments"])["actions"])
    return out


@pytest.mark.parametrize("fmt", ["lerobot", "robomimic"])
def test_a_run_takes_its_train_windows_from_an_exported_dataset(third_party, tmp_path, fmt):
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from roboicl_core import plugins
    from roboicl_core.demo_store import DemoStore
    from roboicl_core.evaluate import run_suite
    from roboicl_core.settings import resolve
    from tests.support import toy_plugin

    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)

    def settings(run_dir, *extra):
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=["embodiment=toy_arm", "layouts=1", "video=false", "shots=2",
                                               "blocks_per_demo=2", "horizon=2", f"run_dir={run_dir}",
                                               f"demo_store={tmp_path / 'store'}", *extra])
        return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())

    run_suite(settings(tmp_path / "from_store"), progress=False)  # records two demonstrations
    s = settings(tmp_path / "unused")
    task = s.tasks[0]
    from tests.support.toy_arm import TOY_ARM_SPEC as spec

    demos = DemoStore(tmp_path / "store").load(task.embodiment, task.name, spec, 2)
    out = tmp_path / ("export.hdf5" if fmt == "robomimic" else "export")
    (export_robomimic if fmt == "robomimic" else export_lerobot)(demos, spec, out)
    run_suite(settings(tmp_path / "from_export", f"demos={fmt}", f"demos.path={out}"), progress=False)
    a, b = _train_rows(tmp_path / "from_store"), _train_rows(tmp_path / "from_export")
    assert a and len(a) == len(b)
    np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), atol=1e-6)
