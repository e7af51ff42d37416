"""Secrets: an API key is sent to the provider and appears nowhere else.

Nowhere means: no file of the run directory (results, requests, replies, receipts, blobs, config,
provenance, Hydra's ``.hydra/`` copies, logs), not the directory names, not the console, not an
error message. Keys arrive through the provider's environment variable or, for local servers, as a
literal ``model.api_key``; both are checked, against a real local HTTP provider that also answers
with transient faults (their messages are stored) and, once, with a 401 that echoes the key.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from roboicl_core.artifacts import EpisodeArtifacts, atomic_write_json
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import RequestBuilder
from roboicl_core.secrets import REDACTED, redact_text, scrub
from roboicl_core.types import ActCall, ModelReply, Usage
from tests.support import fake_provider as fp
from tests.support import icl_helpers as h
from tests.support import toy_plugin
from tests.support.toy_arm import TOY_ARM_SPEC

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")

ENV_KEY = "sk-roboicl-env-FAKE-7f3a9c2e1b"
CLI_KEY = "sk-roboicl-cli-FAKE-5d8e0a4f6c"
H = 5


def hold_still() -> dict:
    return {"actions": [[0.0] * 6 + [1.0] for _ in range(H)], "execution_note": "hold still"}


def leaks(root: Path, *keys: str) -> list[str]:
    """Every file (as bytes) or path under ``root`` that holds one of ``keys``."""
    found = []
    for path in sorted(root.rglob("*")):
        if any(k in str(path.relative_to(root)) for k in keys):
            found.append(f"path {path}")
        if path.is_file():
            data = path.read_bytes()
            found += [f"{path}: {k[:14]}..." for k in keys if k.encode() in data]
    return found


def test_dumps_strip_authorization_headers_and_key_values(monkeypatch, tmp_path):
    monkeypatch.setenv("OPENAI_API_KEY", ENV_KEY)
    raw = {
        "request": {"headers": {"Authorization": f"Bearer {ENV_KEY}", "X-Api-Key": ENV_KEY,
                                "api-key": ENV_KEY, "x-goog-api-key": ENV_KEY, "Content-Type": "application/json"}},
        "response": {"choices": [], "echo": f"your key {ENV_KEY} was refused"},
        "api_key": None,
    }
    art = EpisodeArtifacts(tmp_path, "ep", TOY_ARM_SPEC, video=False)
    art.reply(0, ModelReply(call=ActCall("call_1", json.dumps(hold_still())), usage=Usage(calls=1), raw=raw))
    art.receipt(0, {"executed_steps": 0, "detail": f"echo {ENV_KEY}"}, "invalid")
    atomic_write_json(tmp_path / "request_dump.json", raw["request"])
    art.close()
    assert leaks(tmp_path, ENV_KEY) == []
    reply = json.loads((tmp_path / "episodes" / "ep" / "replies" / "0000.json").read_text())
    headers = reply["raw"]["request"]["headers"]
    assert headers["Authorization"] == headers["X-Api-Key"] == headers["api-key"] == REDACTED
    assert headers["Content-Type"] == "application/json"  # only credentials go
    assert reply["raw"]["api_key"] is None  # an unset key reads as unset, not as a redacted one
    assert REDACTED in reply["raw"]["response"]["echo"]
    assert scrub({"Authorization": ""}) == {"Authorization": ""}
    assert redact_text(f"a {ENV_KEY} b") == f"a {REDACTED} b"


@pytest.fixture(scope="module")
def litellm():
    from roboicl_litellm.backend import load_litellm

    return load_litellm()


def test_a_refused_key_echoed_by_the_provider_is_redacted(litellm, monkeypatch):
    from roboicl_core.provider_kit import ProviderError
    from roboicl_litellm.backend import LiteLLMModel

    spec = h.bimanual_spec()
    chunks = h.chain(spec, [0, 15, 30])
    request = RequestBuilder(spec, h.toy_task(spec, 100), 15, train=None, runtime_calibration=h.calibration(),
                             selector=SELECTORS["anchored"](), slots=5, max_steps=100).build(
        chunks, chunks[-1].end_observation, [])
    for key, kw in ((CLI_KEY, {"api_key": CLI_KEY}), (ENV_KEY, {"api_key_env": "ROBOICL_TEST_SECRET_KEY"})):
        monkeypatch.setenv("ROBOICL_TEST_SECRET_KEY", ENV_KEY)
        with fp.FakeProvider(lifetime_s=60) as srv:
            srv.script(fp.status(500, message=f"upstream said: bad key {key}"),
                       fp.status(401, "invalid_api_key", f"Incorrect API key provided: {key}."))
            model = LiteLLMModel("openai/fake-vlm", api_base=srv.url + "/v1", sleep=lambda s: None, **kw)
            with pytest.raises(ProviderError, match="auth") as info:
                model.propose(request)
            assert srv.requests[0].headers["authorization"] == f"Bearer {key}"  # the key was really used
        assert key not in str(info.value) and REDACTED in str(info.value)


def cli(srv_url: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "roboicl_core", "embodiment=toy_arm", "model=litellm",
            "model.name=openai/fake-vlm", f"model.api_base={srv_url}/v1", "layouts=[0]",
            f"step_limit={2 * H}", "video=true", *extra]


@pytest.mark.slow
def test_cli_run_leaves_no_key_anywhere(tmp_path):
    """Through the real command line and Hydra: a literal model.api_key (sent) and an environment key
    (set, not sent), with the provider echoing both in faults and replies on the way."""
    env = toy_plugin.toy_env(tmp_path, OPENAI_API_KEY=ENV_KEY)
    echo = f"{CLI_KEY} / {ENV_KEY}"
    with fp.FakeProvider(lifetime_s=120, default=fp.tool_call(hold_still())) as srv:
        srv.script(fp.status(429, "rate_limit_exceeded", f"slow down {echo}", headers={"Retry-After": "0"}),
                   fp.tool_call(hold_still()),
                   fp.status(500, message=f"boom {echo}"), fp.text_only(f"I saw {echo}"))
        out = subprocess.run(cli(srv.url, f"model.api_key={CLI_KEY}"), env=env, cwd=tmp_path, capture_output=True,
                             text=True, timeout=180)
        assert out.returncode == 0, out.stderr[-3000:]
        assert {r.headers.get("authorization") for r in srv.requests} == {f"Bearer {CLI_KEY}"}
    (run_dir,) = [p.parent for p in (tmp_path / "runs").rglob("results.jsonl")]  # the default place
    assert (run_dir / ".hydra" / "overrides.yaml").exists() and (run_dir / "roboicl.log").exists()
    assert any(run_dir.rglob("*.mp4")) and any(run_dir.glob("blobs/*.jpg"))
    assert leaks(tmp_path, ENV_KEY, CLI_KEY) == []
    assert ENV_KEY not in out.stdout + out.stderr and CLI_KEY not in out.stdout + out.stderr
    failed = [json.loads(p.read_text())["raw"]["failed_attempts"] for p in run_dir.rglob("replies/*.json")]
    assert sum(len(f) for f in failed) == 2  # the fault messages were stored, redacted
    assert "model.api_key=REDACTED" in (run_dir / ".hydra" / "overrides.yaml").read_text()
    assert "api_key: '[redacted]'" in (run_dir / "config.yaml").read_text()


@pytest.mark.slow
def test_cli_multirun_leaves_no_key_in_any_file_or_console_line(tmp_path):
    env = toy_plugin.toy_env(tmp_path)
    sweep = tmp_path / "sweep"
    with fp.FakeProvider(lifetime_s=120, default=fp.tool_call(hold_still())) as srv:
        command = cli(srv.url, f"model.api_key={CLI_KEY}", "video=false", f"hydra.sweep.dir={sweep}", "seed=0,1")
        out = subprocess.run([*command[:3], "-m", *command[3:]],
                             env=env, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (sweep / "multirun.yaml").exists() and len(list(sweep.glob("*/results.jsonl"))) == 2
    assert leaks(tmp_path, CLI_KEY) == []
    assert CLI_KEY not in out.stdout + out.stderr


@pytest.mark.parametrize("secret", ["sk-plain-FAKE-1234", 'sk-"quoted"\\slash-FAKE', "sk-ünïcode-FAKE\u2028x"])
def test_scrubbed_json_is_the_structural_scrub_whatever_the_secret_holds(secret):
    from roboicl_core.artifacts import scrubbed_json

    records = [
        {"raw": {"error": f"401: bad key {secret} (check it)"}, "n": [1.5, 2, None]},
        {"nested": [{"Authorization": "Bearer x"}, {"X-Api-Key": ""}, {"API_KEY": None}]},
        {"note": "nothing to hide", "rows": [[0.1] * 7] * 3},
        {"headers": {"x-goog-api-key": secret}, "text": secret * 2},
    ]
    for record in records:
        for indent in (None, 2):
            expected = json.dumps(scrub(record, [secret]), indent=indent,
                                  separators=None if indent else (",", ":"))
            assert scrubbed_json(record, [secret], indent=indent) == expected
            assert secret not in scrubbed_json(record, [secret], indent=indent)
            assert json.dumps(secret)[1:-1] not in scrubbed_json(record, [secret], indent=indent)
