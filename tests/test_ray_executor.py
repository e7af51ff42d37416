"""``executor=ray`` without a cluster: what an actor sends back, the driver's unpacking, the knobs."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.evaluate import EpisodeRunner, run_suite
from roboicl_core.preflight import pin_for_workers
from roboicl_core.ray_executor import EpisodeActor, WindowLimit, unpack_episode
from roboicl_core.settings import ConfigError, resolve
from tests.support import toy_plugin


def _settings(run_dir: Path, demos: Path, *extra: str):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=[
            "embodiment=toy_arm", "layouts=[0,1]", "video=false", "model.noise_m=0.003", "shots=1",
            "blocks_per_demo=2", "horizon=2", f"run_dir={run_dir}", f"demo_store={demos}", *extra,
        ])
    return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


def _files(run_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes()
            for p in [*run_dir.glob("episodes/*/requests/*.json"), *run_dir.glob("episodes/*/receipts.jsonl"),
                      *run_dir.glob("episodes/*/spec.json"), *run_dir.glob("blobs/*")]}


def test_an_actor_returns_episodes_the_driver_unpacks_to_a_local_runs_files(third_party, tmp_path):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    local = run_suite(_settings(tmp_path / "local", tmp_path / "demos"), progress=False)
    settings = _settings(tmp_path / "remote", tmp_path / "demos")
    driver = EpisodeRunner(settings)
    task = settings.tasks[0]
    driver._train(task, 2)  # the driver records/reads TRAIN; the actor never opens the store
    actor = EpisodeActor(settings, EpisodeRunner, driver.trains, secrets=())
    try:
        run_dir = Path(settings.run_dir)
        run_dir.mkdir(parents=True)
        partial = run_dir / "episodes" / local[0]["key"]
        (partial / "requests").mkdir(parents=True)
        (partial / "requests" / "0099.json").write_text("{}")  # an interrupted attempt's leftovers
        rows = [unpack_episode(run_dir, *actor.run(task.name, layout)) for layout in (0, 1)]
        assert not any(actor.root.glob("episodes/*")) and not (actor.root / "blobs").exists()
    finally:
        actor.close()
    assert not actor.root.exists()
    same = ("key", "score", "model_calls", "steps", "tokens_in", "ended_by")
    assert [tuple(r[k] for k in same) for r in rows] == [tuple(r[k] for k in same) for r in local]
    a, b = _files(tmp_path / "local"), _files(tmp_path / "remote")
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    assert not (partial / "requests" / "0099.json").exists()
    assert [p.name for p in run_dir.iterdir() if p.name.startswith(".")] == []  # no staging left


def test_the_run_wide_window_limit_counts_requests_and_tokens():
    limit = WindowLimit(requests=2, tokens=1000)
    assert limit.take(400) is None and limit.take(400) is None
    pause = limit.take(10)  # a third request in the minute waits for the first to leave the window
    assert pause is not None and 59 < pause <= 60
    tokens = WindowLimit(requests=None, tokens=1000)
    assert tokens.take(900) is None and tokens.take(200) is not None and tokens.take(100) is None


@pytest.mark.parametrize("override, message", [
    ("executor.name=slurm", "use executor=local or executor=ray"),
    ("+executor.workers=3", "takes no option workers"),
    ("executor.num_cpus=0", "executor.num_cpus=0 is not valid"),
    ("executor.env=OPENAI_API_KEY", "use a list of variable names"),
])
def test_executor_knobs_are_checked(tmp_path, override, message):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["executor=ray", override, f"run_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=message):
        resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


def test_executor_ray_settings_are_not_part_of_where_a_run_lives(tmp_path):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["executor=ray", "executor.address=ray://head:10001", "concurrency=4",
                                           f"run_dir={tmp_path}"])
    settings = resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())
    assert settings.executor == "ray"
    assert settings.executor_options == {"address": "ray://head:10001", "num_cpus": 1, "env": []}
    from roboicl_core.evaluate import fingerprint

    local = resolve(OmegaConf.to_container(_local(tmp_path), resolve=True), plugins.registry())
    assert fingerprint(settings) == fingerprint(local)  # a run resumes on a cluster or here


def _local(tmp_path):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        return compose("config", overrides=[f"run_dir={tmp_path}"])


def test_a_multirun_pins_what_remote_workers_would_resolve_elsewhere(tmp_path):
    env = {"ROBOICL_DEMO_STORE": "~/my demos"}
    args = ["-m", "memory=anchored,first_recent", "hydra.sweep.dir=sweeps/a"]
    pinned = pin_for_workers(args, cwd=tmp_path, environ=env)
    assert pinned[:2] == args[:2]
    assert pinned[2] == f"hydra.sweep.dir={tmp_path}/sweeps/a"
    assert pinned[3] == f"demo_store='{Path('~/my demos').expanduser()}'"
    # An explicit store, an absolute sweep directory and a single run are left as they are.
    assert pin_for_workers(["-m", "demo_store=/s", "hydra.sweep.dir=/abs"], tmp_path, env) == \
        ["-m", "demo_store=/s", "hydra.sweep.dir=/abs"]
    assert pin_for_workers(["shots=1"], tmp_path, env) == ["shots=1"]
