"""Reading a run directory: requests, replies, receipts and progress of each episode, and its spec.json."""

from __future__ import annotations

import html
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from .. import request_diff
from ..artifacts import read_jsonl
from ..grammar import END_OF_REFERENCE
from ..request_files import expand_all, read_stored
from ..types import ARM_ACTION_WIDTH

PAGE = "viewer.html"
KIND_LABELS = {
    "execution": "executed", "invalid": "invalid act", "no_call": "no act call",
    "safety_hold": "safety hold", "vetoed": "vetoed", "rejected": "guard rejected", "no_receipt": "pending",
}

esc = partial(html.escape, quote=True)


# --------------------------------------------------------------------------------------------------
# Reading a run directory
# --------------------------------------------------------------------------------------------------


@dataclass
class Item:
    """One thing a request showed, in order: an observation, an executed/rejected exchange, a gap,
    a notice, or the boundary between two TRAIN demonstrations."""

    kind: str  # "obs" | "exchange" | "gap" | "notice" | "demo_end"
    step: int | None = None
    sha256: str | None = None
    width: int | None = None
    height: int | None = None
    interval: tuple[int, int] | None = None
    executed_steps: int | None = None
    label: str = ""
    detail: str = ""
    current: bool = False
    state: dict[str, Any] | None = None  # an observation's robot_state, as the model read it


@dataclass
class RequestContext:
    """What one request carried, split at the end of the fixed TRAIN reference."""

    step: int
    horizon: int
    image_count: int
    train: list[Item]
    live: list[Item]
    meta: dict[str, Any]
    instructions: str
    action_dim: int | None

    @property
    def train_signature(self) -> tuple[str, ...]:
        return tuple(i.sha256 or "" for i in self.train if i.kind == "obs")


@dataclass
class CallView:
    index: int
    request: RequestContext | None
    reply: dict[str, Any] | None
    receipts: list[tuple[str, dict[str, Any]]]
    actions: list[list[float]] | None = None
    note: str = ""
    arguments_error: str = ""
    score_before: dict[str, Any] | None = None
    score_after: dict[str, Any] | None = None
    changes: Any = None
    """``request_diff.RequestDiff`` against the previous call's request (``None`` for the first)."""
    request_is_delta: bool = False
    """The request file holds only what changed against an earlier request (``request_files``)."""

    @property
    def kind(self) -> str:
        kinds = [k for k, _ in self.receipts]
        if "safety_hold" in kinds:
            return "safety_hold"
        if not kinds:
            return "no_receipt"
        kind, receipt = self.receipts[0]
        if kind == "execution" and not receipt.get("executed_steps"):
            return "vetoed" if any(e.get("type") == "action_vetoed"
                                   for e in receipt.get("controller_events") or []) else "rejected"
        return kind


@dataclass
class EpisodeView:
    key: str
    dir: Path
    row: dict[str, Any] | None
    calls: list[CallView]
    progress: list[dict[str, Any]]
    arms: list[str]
    bounds: tuple[float, float] | None
    spec: dict[str, Any] | None = None
    """The episode's ``spec.json`` (arms, row layout, bounds, cameras, state keys)."""
    has_video: bool = False
    notes: list[str] = field(default_factory=list)


def _read_json(path: Path) -> Any:
    if not path.is_file():  # missing, or a FIFO or device that would block the read
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _loads(text: str) -> Any:
    try:
        return json.loads(text)
    except (TypeError, json.JSONDecodeError):
        return None


def parse_request(data: dict[str, Any]) -> RequestContext:
    """Split a stored request into TRAIN and LIVE items in the order the model saw them."""
    train: list[Item] = []
    live: list[Item] = []
    target = live
    # A request without the END marker has no TRAIN part (zero-shot): everything is LIVE.
    has_train = any(
        p.get("type") == "text" and p.get("text") == END_OF_REFERENCE
        for m in data.get("messages", []) for p in m.get("parts", ())
    )
    if has_train:
        target = train
    pending_obs: dict[str, Any] | None = None
    for message in data.get("messages", []):
        mtype = message.get("type")
        if mtype == "tool_call":  # shown through the receipt that answers it
            continue
        if mtype == "tool_result":
            receipt = _loads(message.get("output", "")) or {}
            target.append(_exchange_item(receipt))
            continue
        for part in message.get("parts", ()):
            ptype = part.get("type")
            if ptype == "image":
                obs = pending_obs or {}
                target.append(Item("obs", step=obs.get("observation_step"), sha256=part.get("sha256"),
                                   width=part.get("width"), height=part.get("height"),
                                   label=obs.get("source") or ("TRAIN" if target is train else "LIVE"),
                                   state=obs.get("robot_state")))
                if obs.get("end_of_example"):
                    target.append(Item("demo_end"))
                pending_obs = None
                continue
            text = part.get("text", "") if ptype == "text" else ""
            if text == END_OF_REFERENCE:
                target = live
            elif text.startswith("<TRAJECTORY_GAP>"):
                target.append(_gap_item(text))
            elif text.startswith("{"):
                body = _loads(text)
                if not isinstance(body, dict) or "head_camera_calibration" in body:
                    continue
                if "observation_step" in body and "robot_state" in body:
                    pending_obs = body
                elif body.get("error") or body.get("type"):
                    target.append(Item("notice", step=body.get("observation_step"),
                                       label=str(body.get("error") or body.get("type")),
                                       detail=str(body.get("reason") or body.get("detail") or "")))
    step = int(data.get("step", 0))
    for item in reversed(live):
        if item.kind == "obs":
            item.current = item.step == step
            break
    return RequestContext(
        step=step, horizon=int(data.get("horizon", 0)), image_count=int(data.get("image_count", 0)),
        train=train, live=live, meta=data.get("meta") or {},
        instructions=data.get("instructions", ""), action_dim=_action_dim(data.get("tool") or {}),
    )


def _exchange_item(receipt: dict[str, Any]) -> Item:
    interval = receipt.get("executed_step_interval")
    executed = receipt.get("executed_steps")
    if receipt.get("error"):
        return Item("exchange", step=receipt.get("observation_step"), executed_steps=0,
                    label=str(receipt["error"]), detail=str(receipt.get("detail", "")))
    events = [e.get("type", "") for e in receipt.get("controller_events") or [] if isinstance(e, dict)]
    return Item("exchange", interval=tuple(interval) if interval else None, executed_steps=executed,
                label=", ".join(events), detail="")


def _gap_item(text: str) -> Item:
    body = _loads(text.removeprefix("<TRAJECTORY_GAP>").removesuffix("</TRAJECTORY_GAP>")) or {}
    interval = body.get("omitted_action_interval")
    chunks = (body.get("summary") or {}).get("chunks") or []
    notes = [c.get("execution", {}).get("execution_note", "") for c in chunks if isinstance(c, dict)]
    # An episode boundary omits no steps: its interval is [null, null], shown as none.
    iv = interval if isinstance(interval, list) and len(interval) == 2 and None not in interval else None
    return Item("gap", interval=(int(iv[0]), int(iv[1])) if iv else None,
                label=f"{body.get('source', '')} {body.get('reason', '')}".strip(),
                detail=f"{len(chunks)} chunk(s) omitted" + (f"; last note: {notes[-1]}" if notes else ""))


def _action_dim(tool: dict[str, Any]) -> int | None:
    try:
        return int(tool["parameters"]["properties"]["actions"]["items"]["minItems"])
    except (KeyError, TypeError, ValueError):
        return None


def arm_names(spec: dict[str, Any] | None, action_dim: int | None) -> list[str]:
    """Arm names in action-row order, from the episode's ``spec.json`` (7 numbers per arm)."""
    arms = [str(a["name"]) for a in (spec or {}).get("arms") or [] if isinstance(a, dict) and "name" in a]
    if arms:
        return arms
    n = max(1, (action_dim or ARM_ACTION_WIDTH) // ARM_ACTION_WIDTH)
    return ["arm"] if n == 1 else [f"arm{i}" for i in range(n)]


def step_bounds(spec: dict[str, Any] | None) -> tuple[float, float] | None:
    """Per-step translation (m) and rotation (rad) bounds the episode ran with."""
    try:
        assert spec is not None
        return float(spec["max_translation_m"]), float(spec["max_rotation_rad"])
    except AssertionError:
        return None
    except (KeyError, TypeError, ValueError):
        return None


def _score_at(progress: Sequence[dict[str, Any]], step: int | None) -> dict[str, Any] | None:
    if step is None:
        return None
    best = None
    for p in progress:  # sorted by step; the last record of a step wins
        if p.get("step", 0) > step:
            break
        best = p
    return best


def load_episode(run_dir: str | os.PathLike[str], key: str, row: dict[str, Any] | None = None) -> EpisodeView:
    """Everything one episode's page shows, read from ``episodes/<key>/``."""
    ep_dir = Path(run_dir) / "episodes" / key
    progress = sorted(read_jsonl(ep_dir / "progress.jsonl"), key=lambda p: p.get("step", 0))
    receipts: dict[int, list[tuple[str, dict[str, Any]]]] = {}
    for rec in read_jsonl(ep_dir / "receipts.jsonl"):
        entry = (rec.get("kind", ""), rec.get("receipt") or {})
        receipts.setdefault(int(rec.get("call", -1)), []).append(entry)
    indices = sorted({int(p.stem) for d in ("requests", "replies") for p in (ep_dir / d).glob("[0-9]*.json")
                      if p.stem.isdigit()} | {i for i in receipts if i >= 0})
    calls = []
    previous: dict[str, Any] | None = None
    stored = read_stored(ep_dir)
    requests = expand_all(stored)
    for i in indices:
        req = requests.get(i)
        call = CallView(i, parse_request(req) if isinstance(req, dict) else None,
                        _read_json(ep_dir / "replies" / f"{i:04d}.json"), receipts.get(i, []),
                        request_is_delta="delta" in stored.get(i, {}))
        if isinstance(req, dict):
            call.changes = request_diff.diff(previous, req) if previous is not None else None
            previous = req
        _parse_arguments(call)
        if call.request is not None:
            call.score_before = _score_at(progress, call.request.step)
            end = next((r.get("executed_step_interval") for _, r in call.receipts
                        if r.get("executed_steps")), None)
            call.score_after = _score_at(progress, end[1]) if end else call.score_before
        calls.append(call)
    first = next((c.request for c in calls if c.request is not None), None)
    spec = _read_json(ep_dir / "spec.json")
    spec = spec if isinstance(spec, dict) else None
    view = EpisodeView(key, ep_dir, row, calls, progress, arm_names(spec, first.action_dim if first else None),
                       step_bounds(spec), spec=spec, has_video=(ep_dir / "video.mp4").exists())
    if spec is None:
        view.notes.append("This episode has no spec.json (an older run directory): arms are numbered and "
                          "bounds are not drawn.")
    if row is None:
        view.notes.append("This episode has no row in results.jsonl yet: it is running or was interrupted.")
    return view


# --------------------------------------------------------------------------------------------------
# Trajectories and per-call accounting, derived from the requests, replies and receipts
# --------------------------------------------------------------------------------------------------


def state_prefixes(spec: dict[str, Any] | None, arms: Sequence[str]) -> dict[str, str]:
    """Each arm's robot_state key prefix (``""`` for a single arm, e.g. ``"left_"`` for two)."""
    found = {str(a.get("name")): str(a.get("state_prefix", "")) for a in (spec or {}).get("arms") or []
             if isinstance(a, dict)}
    return {arm: found.get(arm, "") for arm in arms}


def _floats(state: dict[str, Any] | None, key: str, n: int | None = None) -> list[float] | None:
    v = (state or {}).get(key)
    if not isinstance(v, list) or (n is not None and len(v) != n):
        return None
    try:
        return [float(x) for x in v]
    except (TypeError, ValueError):
        return None


def _pose(state: dict[str, Any] | None, prefix: str) -> list[float] | None:
    return _floats(state, f"{prefix}ee_pose", 7)


@dataclass
class Measured:
    """One arm's proprioception at a decision point, as the request at that step carried it."""

    step: int
    pose: list[float] | None
    """End-effector pose [x, y, z, qw, qx, qy, qz] (world frame)."""
    joints: list[float] | None
    gripper: float | None


def decision_states(view: EpisodeView) -> list[tuple[int, dict[str, Any]]]:
    """(step, robot_state) of each observation a request was built on, once per step, in step order.

    The episode files hold proprioception only where a request carried it: at decision points, not at
    every control step, and not after the last call (the final observation is never sent).
    """
    seen: dict[int, dict[str, Any]] = {}
    for call in view.calls:
        current = next((i for i in call.request.live if i.current), None) if call.request is not None else None
        if current is not None and current.step is not None and current.state:
            seen.setdefault(current.step, current.state)
    return sorted(seen.items())


def measured(view: EpisodeView) -> dict[str, list[Measured]]:
    """Per arm, the measured pose, joints and gripper at each decision point."""
    prefixes = state_prefixes(view.spec, view.arms)
    states = decision_states(view)
    return {arm: [Measured(step, _pose(s, p), _floats(s, f"{p}arm_joint_state"),
                           (g[0] if (g := _floats(s, f"{p}ee_joint_state", 1)) else None))
                  for step, s in states]
            for arm, p in prefixes.items()}


def commanded_poses(view: EpisodeView) -> dict[str, list[tuple[int, list[float], float]]]:
    """Per arm, (step, commanded EE pose, gripper target) for every executed row.

    Rebuilt as the executor accumulates a chunk (instructions: start from the latest observed pose;
    ``p += d``, ``q = exp(r) ⊗ q``); each pose is stamped with the step at which it should be reached,
    so it lines up with the pose measured at that step.
    """
    from ..geometry import accumulate_pose

    prefixes = state_prefixes(view.spec, view.arms)
    width = ARM_ACTION_WIDTH
    out: dict[str, list[tuple[int, list[float], float]]] = {arm: [] for arm in view.arms}
    for call in view.calls:
        req = call.request
        receipt = next((r for k, r in call.receipts if k == "execution" and r.get("executed_steps")), None)
        if req is None or receipt is None or not call.actions:
            continue
        current = next((i for i in req.live if i.current), None)
        start = int(receipt["executed_step_interval"][0])
        for a, arm in enumerate(view.arms):
            pose = _pose(current.state if current else None, prefixes[arm])
            if pose is None:
                continue
            for i, row in enumerate(call.actions[: int(receipt["executed_steps"])]):
                seg = row[a * width:(a + 1) * width]
                pose = [float(v) for v in accumulate_pose(pose, seg[:6])]
                out[arm].append((start + i + 1, pose, float(seg[6])))
    return out


def video_frame_steps(view: EpisodeView) -> list[int]:
    """The step shown by each frame of ``video.mp4``, in order.

    The recorder writes one frame at reset and one after every committed interaction (an executed
    chunk or a safety hold), so frame k shows the observation at the end of the k-th commit.
    """
    steps = [0]
    for call in view.calls:
        for kind, r in call.receipts:
            iv = r.get("executed_step_interval")
            committed = kind == "safety_hold" or (kind == "execution" and r.get("executed_steps"))
            if committed and isinstance(iv, list) and len(iv) == 2 and isinstance(iv[1], int):
                steps.append(iv[1])
    return steps


def call_flags(call: CallView, arms: Sequence[str]) -> dict[str, Any]:
    """What the calls filter selects on: the outcome group, whether a gate judged or reused the plan,
    and the arms whose executed rows moved (non-zero increments or a gripper change)."""
    kind = call.kind
    group = {"execution": "executed", "safety_hold": "hold", "no_receipt": "pending"}.get(kind, "refused")
    kinds = [k for k, _ in call.receipts]
    reused = any(r.get("reused_steps") for _, r in call.receipts)
    executed = next((r for k, r in call.receipts if k == "execution" and r.get("executed_steps")), None)
    moved = []
    width = ARM_ACTION_WIDTH
    if executed is not None and call.actions:
        rows = call.actions[: int(executed.get("executed_steps") or 0)]
        for a, arm in enumerate(arms):
            seg = [r[a * width:(a + 1) * width] for r in rows if len(r) >= (a + 1) * width]
            grips = {round(s[6], 6) for s in seg}
            if any(abs(v) > 1e-9 for s in seg for v in s[:6]) or len(grips) > 1:
                moved.append(arm)
    return {"group": group, "gated": "gate_vote" in kinds or reused, "reused": reused, "arms": moved}


def _parse_arguments(call: CallView) -> None:
    call_json = (call.reply or {}).get("call")
    if not call_json:
        return
    args = _loads(call_json.get("arguments", ""))
    if not isinstance(args, dict):
        call.arguments_error = "the act arguments are not a JSON object"
        return
    call.note = str(args.get("execution_note", ""))
    rows: Any = args.get("actions")  # model output: checked by the conversion below
    try:
        call.actions = [[float(v) for v in row] for row in rows]
    except (TypeError, ValueError):
        call.arguments_error = "the actions are not a numeric matrix"


def episode_keys(run_dir: Path, rows: Sequence[dict[str, Any]]) -> list[str]:
    """Episodes with a result row first (in results order), then unfinished ones on disk."""
    keys = [r["key"] for r in rows if r.get("key")]
    on_disk = sorted(p.name for p in (run_dir / "episodes").glob("*") if p.is_dir()) \
        if (run_dir / "episodes").is_dir() else []
    return list(dict.fromkeys([*keys, *on_disk]))


def inside_run(run_dir: Path, path: Path) -> bool:
    """Whether ``path`` resolves inside ``run_dir`` (an episode folder linked from elsewhere does not)."""
    try:
        return path.resolve().is_relative_to(run_dir.resolve())
    except (OSError, RuntimeError):  # a symlink loop
        return False


def check_run_dir(run_dir: str | os.PathLike[str]) -> Path:
    """The run directory as a Path, or ValueError naming what to pass instead."""
    path = Path(run_dir)
    if not path.is_dir():
        raise ValueError(f"{path} is not a directory; pass a run directory (runs/... or multirun/.../N).")
    if not (path / "results.jsonl").exists() and not (path / "episodes").is_dir():
        raise ValueError(f"{path} holds neither results.jsonl nor episodes/; pass a run directory "
                         "(runs/... or multirun/.../N).")
    return path
