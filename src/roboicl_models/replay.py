"""``model=replay``: answer with the replies an earlier run recorded, call by call, offline.

An earlier run directory holds, per episode, ``episodes/<key>/replies/NNNN.json`` (the reply of
call ``NNNN`` as ``roboicl_core.artifacts.EpisodeArtifacts.reply`` wrote it) and
``episodes/<key>/requests/NNNN.json`` (the request as sent). Replies are looked up by the episode
key (``EpisodeInfo.episode_id``) and the call index, so the same configuration replays the same
decisions without a provider — for re-rendering videos and reports, for debugging the executor, or
for checking that a code change leaves requests unchanged.

With ``strict_prefix`` (the default) every call first checks that the request's stable-prefix hash
equals the recorded request's: a different hash means the instructions, the tool or the TRAIN
context changed, so the recorded replies answer a different question, and replay stops with an
error instead of producing misleading results. Recorded usage is replayed unchanged so the results
tables of a replay match the original run.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

from roboicl_core import hookimpl
from roboicl_core.contracts import EpisodeInfo
from roboicl_core.types import ActCall, ModelReply, Usage

_USAGE_FIELDS = {f.name for f in fields(Usage)}


class ReplayConfigError(ValueError):
    """``model.run_dir`` is missing or holds no recorded episodes."""


class ReplayError(RuntimeError):
    """The replayed episode cannot be answered from the recording (missing or mismatched call)."""


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ReplayError(f"{path} is not valid JSON ({exc.msg}); the recording is damaged.") from None


def reply_from_record(record: dict[str, Any], source: str = "") -> ModelReply:
    """A ``ModelReply`` from one recorded reply file's data."""
    call_data = record.get("call")
    call = None
    if call_data is not None:
        call = ActCall(call_id=str(call_data.get("call_id") or ""), arguments=str(call_data.get("arguments") or ""),
                       reasoning=tuple(call_data.get("reasoning") or ()))
    usage_data = record.get("usage") or {}
    usage = Usage(**{k: v for k, v in usage_data.items() if k in _USAGE_FIELDS})
    error = record.get("error")
    if call is None and not error:
        error = "the recorded reply held no act tool call"
    return ModelReply(call=call, usage=usage, error=error, raw={"replay_of": source, "raw": record.get("raw")})


class ReplayModel:
    """Replay the replies an earlier run recorded, call by call, offline: ``model=replay model.run_dir=runs/...``.

    Options:
        run_dir: the earlier run directory (holds results.jsonl and episodes/)
        strict_prefix: stop if a request's stable prefix differs from the recorded one
    """

    name = "replay"
    privileged = False

    @property
    def label(self) -> str:
        """The model as results name it: the plugin's name (no variants to tell apart)."""
        return self.name

    def __init__(self, run_dir: str | None = None, strict_prefix: bool = True) -> None:
        if not run_dir:
            raise ReplayConfigError(
                "model=replay needs the run directory to replay; set model.run_dir=runs/<earlier run>."
            )
        self.run_dir = Path(run_dir).expanduser()
        if not (self.run_dir / "episodes").is_dir():
            raise ReplayConfigError(
                f"model.run_dir={run_dir} holds no episodes/ directory; point it at the run directory "
                f"of an earlier run (it contains results.jsonl and episodes/)."
            )
        self.strict_prefix = bool(strict_prefix)
        self._dir: Path | None = None
        self._key = ""
        self._index = 0

    def recorded_episodes(self) -> list[str]:
        return sorted(p.name for p in (self.run_dir / "episodes").iterdir() if (p / "replies").is_dir())

    def start_episode(self, info: EpisodeInfo) -> None:
        key = info.episode_id
        episode = self.run_dir / "episodes" / key
        if not key or not (episode / "replies").is_dir():
            known = self.recorded_episodes()
            shown = ", ".join(known[:8]) + (" ..." if len(known) > 8 else "")
            raise ReplayError(
                f"{self.run_dir} holds no recording of episode {key!r}; it has: {shown or '(none)'}. "
                "Replay with the same task, layouts, shots and seed as the recorded run."
            )
        self._dir = episode
        self._key = key
        self._index = 0

    def propose(self, request: Any) -> ModelReply:
        if self._dir is None:
            raise RuntimeError("start_episode() must be called before propose()")
        index = self._index
        reply_path = self._dir / "replies" / f"{index:04d}.json"
        if not reply_path.exists():
            count = len(list((self._dir / "replies").glob("*.json")))
            raise ReplayError(
                f"episode {self._key!r} asks for call {index} but the recording holds {count} replies; the "
                "replayed episode diverged from the recorded one (different step limit, horizon or "
                "simulator behaviour)."
            )
        request_path = self._dir / "requests" / f"{index:04d}.json"
        recorded_step = None
        if self.strict_prefix or request_path.exists():
            if not request_path.exists():
                raise ReplayError(
                    f"{request_path} is missing, so the stable prefix cannot be checked; restore it or "
                    "set model.strict_prefix=false."
                )
            recorded = _read_json(request_path)
            recorded_step = recorded.get("step")
            want = recorded.get("stable_prefix_hash")
            have = getattr(request, "stable_prefix_hash", None)
            if self.strict_prefix and want != have:
                raise ReplayError(
                    f"episode {self._key!r} call {index}: the request's stable prefix hash {str(have)[:16]}… "
                    f"differs from the recorded {str(want)[:16]}…, so the instructions, the act tool or "
                    "the TRAIN context changed since the recording and its replies answer a different "
                    "request. Replay with the recorded configuration, or set model.strict_prefix=false "
                    "to replay anyway."
                )
        reply = reply_from_record(_read_json(reply_path), str(reply_path))
        reply.raw["recorded_step"] = recorded_step
        reply.raw["step"] = getattr(request, "step", None)
        self._index += 1
        return reply


@hookimpl
def roboicl_register(registrar):
    registrar.model("replay", ReplayModel)
