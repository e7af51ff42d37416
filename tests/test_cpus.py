"""cpus: an episode process's share of the machine's cores, handed to the processes it starts."""

from __future__ import annotations

import pytest

from roboicl_core import cpus


def test_without_a_share_a_process_has_every_core_it_may_run_on(monkeypatch):
    monkeypatch.delenv(cpus.ENV, raising=False)
    assert cpus.cpus_per_episode() == cpus.machine_cpus() >= 1
    monkeypatch.setenv(cpus.ENV, "nonsense")
    assert cpus.cpus_per_episode() == cpus.machine_cpus()


def test_workers_get_their_share_and_a_worker_of_a_worker_a_share_of_that(monkeypatch):
    monkeypatch.setenv(cpus.ENV, "8")
    assert cpus.share_among(4) == "2.0"
    cpus.declare_share(cpus.share_among(4))
    assert cpus.cpus_per_episode() == 2.0
    assert cpus.share_among(8) == "0.25"


def test_a_concurrency_worker_declares_the_share_the_driver_gave_it(monkeypatch):
    from roboicl_core import parallel

    monkeypatch.setenv(cpus.ENV, "2")
    monkeypatch.setattr(parallel, "_WORKER", {})  # the worker state this process would keep
    parallel._start_worker(None, (), None, cpus.share_among(2))
    assert cpus.cpus_per_episode() == 1.0


@pytest.mark.parametrize(("n_jobs", "share"), [(2, 2.0), (-1, 1.0), (-2, 4 / 3), (1, None), ("x", None)])
def test_a_joblib_job_shares_the_cores_with_the_launchers_other_jobs(monkeypatch, n_jobs, share):
    from omegaconf import OmegaConf

    from roboicl_core import __main__ as entry

    class Hydra:  # what HydraConfig.get() gives a job: its launcher's settings
        launcher = OmegaConf.create({"n_jobs": n_jobs})

    monkeypatch.setattr("hydra.core.hydra_config.HydraConfig.get", staticmethod(lambda: Hydra))
    monkeypatch.setattr(cpus, "machine_cpus", lambda: 4)
    monkeypatch.delenv(cpus.ENV, raising=False)
    entry._declare_launcher_share()
    assert cpus.cpus_per_episode() == pytest.approx(4.0 if share is None else share)


def _cgroup(root, **files):
    """A fake cgroup mount: cpu_max is v2's cpu.max; quota and period are v1's cpu/cpu.cfs_*_us."""
    names = {"cpu_max": "cpu.max", "quota": "cpu/cpu.cfs_quota_us", "period": "cpu/cpu.cfs_period_us"}
    for key, text in files.items():
        (root / names[key]).parent.mkdir(parents=True, exist_ok=True)
        (root / names[key]).write_text(text + "\n")
    return root


@pytest.mark.parametrize(("files", "quota"), [
    ({"cpu_max": "200000 100000"}, 2.0),
    ({"cpu_max": "150000 100000"}, 1.5),
    ({"cpu_max": "max 100000"}, None),
    ({"quota": "50000", "period": "100000"}, 0.5),
    ({"quota": "-1", "period": "100000"}, None),
    ({"cpu_max": "300000 100000", "quota": "100000", "period": "100000"}, 1.0),
    ({"cpu_max": "garbage", "quota": "", "period": "100000"}, None),
    ({"cpu_max": "100000 0"}, None),
    ({}, None),
])
def test_the_cgroup_quota_is_read_from_v2_and_v1_files_and_the_tighter_one_wins(tmp_path, files, quota):
    assert cpus.cgroup_quota(_cgroup(tmp_path, **files)) == quota


def test_a_container_quota_bounds_the_affinity_mask_rounding_a_fraction_up(tmp_path, monkeypatch):
    monkeypatch.setattr(cpus.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    assert cpus.machine_cpus(_cgroup(tmp_path / "v2", cpu_max="200000 100000")) == 2
    assert cpus.machine_cpus(_cgroup(tmp_path / "v1", quota="150000", period="100000")) == 2
    assert cpus.machine_cpus(_cgroup(tmp_path / "small", cpu_max="10000 100000")) == 1
    assert cpus.machine_cpus(_cgroup(tmp_path / "wide", cpu_max="800000 100000")) == 4  # the mask is fewer
    assert cpus.machine_cpus(_cgroup(tmp_path / "none", cpu_max="max 100000")) == 4
    assert cpus.machine_cpus(tmp_path / "absent") == 4


def test_without_an_affinity_call_the_quota_bounds_the_machines_cores(tmp_path, monkeypatch):
    monkeypatch.delattr(cpus.os, "sched_getaffinity")
    monkeypatch.setattr(cpus.os, "cpu_count", lambda: 8)
    assert cpus.machine_cpus(_cgroup(tmp_path, cpu_max="300000 100000")) == 3
    assert cpus.machine_cpus(tmp_path / "absent") == 8
