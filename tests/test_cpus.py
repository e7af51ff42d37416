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
