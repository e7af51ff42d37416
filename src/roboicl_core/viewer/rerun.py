"""Rerun recording of an episode (optional extra ``rerun``): cameras, poses, score and transcript on one timeline."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..artifacts import read_jsonl
from .read import KIND_LABELS, EpisodeView, Item, _pose, check_run_dir, commanded_poses, load_episode, state_prefixes

# --------------------------------------------------------------------------------------------------
# Rerun recording (optional extra)
# --------------------------------------------------------------------------------------------------

def camera_tiles(spec: dict[str, Any] | None) -> list[tuple[str, int, int]]:
    """(camera, x0, x1) of each tile of the mosaic, from ``spec.json``; [] for one camera."""
    cams = [c for c in (spec or {}).get("cameras") or [] if isinstance(c, dict)]
    if len(cams) < 2:
        return []
    return [(str(c["name"]), int(c["tile_x"][0]), int(c["tile_x"][1])) for c in cams]


def export_rerun(run_dir: str | os.PathLike[str], key: str, out: str | os.PathLike[str] | None = None) -> Path:
    """Write ``episodes/<key>/episode.rrd``: camera streams, commanded vs measured EE poses per arm,
    gripper targets, score and stages, and the model transcript on one ``step`` timeline."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise ImportError("the Rerun export needs rerun-sdk; install the extra: "
                          "pip install 'roboicl[rerun]'") from exc
    run_dir = check_run_dir(run_dir)
    if not (run_dir / "episodes" / key).is_dir():
        known = ", ".join(sorted(p.name for p in (run_dir / "episodes").glob("*") if p.is_dir())) or "none"
        raise ValueError(f"{key!r} is not an episode of {run_dir}; episodes: {known}.")
    rows = {r.get("key"): r for r in read_jsonl(run_dir / "results.jsonl")}
    view = load_episode(run_dir, key, rows.get(key))
    first = next((c.request for c in view.calls if c.request is not None), None)
    if first is None:
        raise ValueError(f"episode {key!r} has no stored requests to export.")
    out = Path(out) if out is not None else view.dir / "episode.rrd"

    rec = rr.RecordingStream("roboicl", recording_id=f"{run_dir.resolve().name}/{key}")
    rec.save(out)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("transcript/instructions", rr.TextDocument(first.instructions), static=True)

    _log_observations(rec, rr, view, run_dir, camera_tiles(view.spec), state_prefixes(view.spec, view.arms))
    _log_commands(rec, rr, view)
    _log_progress(rec, rr, view)
    _log_transcript(rec, rr, view)
    rec.flush(blocking=True)
    rec.disconnect()
    return out


def _log_observations(rec: Any, rr: Any, view: EpisodeView, run_dir: Path, tiles: Sequence[tuple[str, int, int]],
                      prefixes: dict[str, str]) -> None:
    """Each observed step: the camera tiles and the measured EE pose and path of every arm."""
    import numpy as np
    from PIL import Image  # a dependency of rerun-sdk

    observed: dict[int, Item] = {}
    for call in view.calls:
        for it in call.request.live if call.request is not None else ():
            if it.kind == "obs" and it.step is not None:
                observed.setdefault(it.step, it)
    paths: dict[str, list[list[float]]] = {arm: [] for arm in view.arms}
    for step in sorted(observed):
        it = observed[step]
        rec.set_time("step", sequence=step)
        blob = run_dir / "blobs" / f"{it.sha256}.jpg"
        if blob.exists():
            if tiles:
                pixels = np.asarray(Image.open(blob).convert("RGB"))
                for name, x0, x1 in tiles:
                    rec.log(f"cameras/{name}", rr.Image(pixels[:, x0:x1]).compress(jpeg_quality=90))
            else:
                rec.log("cameras/image", rr.EncodedImage(path=blob))
        for arm in view.arms:
            pose = _pose(it.state, prefixes[arm])
            if pose is None:
                continue
            paths[arm].append(pose[:3])
            # rerun-sdk types Transform3D's quaternion as a Quaternion; it takes an [x, y, z, w] list (the
            # ignore is unused where the optional extra is not installed, as in CI).
            rec.log(f"world/{arm}/measured", rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose),  # type: ignore[arg-type, unused-ignore]
                                                            axis_length=0.05))
            rec.log(f"world/{arm}/measured_path", rr.LineStrips3D([paths[arm]], colors=[[53, 114, 176]]))
            for i, axis in enumerate("xyz"):
                rec.log(f"pose/{arm}/{axis}/measured", rr.Scalars(pose[i]))


def _log_commands(rec: Any, rr: Any, view: EpisodeView) -> None:
    """The commanded EE poses (integrated from the executed rows) and gripper targets."""
    for arm, entries in commanded_poses(view).items():
        trail: list[list[float]] = []
        for step, pose, grip in entries:
            rec.set_time("step", sequence=step)
            trail.append(pose[:3])
            # rerun-sdk's Quaternion type again (see the measured poses above)
            rec.log(f"world/{arm}/commanded", rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose),  # type: ignore[arg-type, unused-ignore]
                                                             axis_length=0.03))
            rec.log(f"world/{arm}/commanded_path", rr.LineStrips3D([trail], colors=[[209, 73, 91]]))
            for i, axis in enumerate("xyz"):
                rec.log(f"pose/{arm}/{axis}/commanded", rr.Scalars(pose[i]))
            rec.log(f"gripper/{arm}/target", rr.Scalars(grip))


def _log_progress(rec: Any, rr: Any, view: EpisodeView) -> None:
    """The privileged score per step and each stage when first reached."""
    reached: set[str] = set()
    for p in view.progress:
        rec.set_time("step", sequence=int(p.get("step", 0)))
        rec.log("score", rr.Scalars(float(p.get("score", 0))))
        for stage in p.get("stages") or []:
            if stage not in reached:
                reached.add(stage)
                rec.log("score/stages", rr.TextLog(f"stage reached: {stage} (score {p.get('score')})"))


def _log_transcript(rec: Any, rr: Any, view: EpisodeView) -> None:
    """Per call: the request, the reply, the receipts and the act matrix as text."""
    for call in view.calls:
        if call.request is None:
            continue
        rec.set_time("step", sequence=call.request.step)
        usage = (call.reply or {}).get("usage") or {}
        rec.log("transcript/request", rr.TextLog(
            f"call {call.index}: request at step {call.request.step}, {call.request.image_count} images, "
            f"{usage.get('input_tokens', 0)} tokens in ({usage.get('cached_input_tokens', 0)} cached)"))
        error = (call.reply or {}).get("error") or call.arguments_error
        said = f"note: {call.note}" if call.note else f"error: {error}"
        rec.log("transcript/reply", rr.TextLog(f"call {call.index}: {said}",
                                               level="INFO" if call.actions else "WARN"))
        for kind, r in call.receipts:
            text = (f"call {call.index}: {KIND_LABELS.get(kind, kind)}, {r.get('executed_steps', 0)} of "
                    f"{r.get('predicted_steps', '-')} rows executed")
            if r.get("error"):
                text += f" ({r['error']})"
            rec.log("transcript/receipt", rr.TextLog(text, level="INFO" if r.get("executed_steps") else "WARN"))
        rec.log("transcript/act", rr.TextDocument(
            "```json\n" + json.dumps({"actions": call.actions, "execution_note": call.note,
                                      "receipts": [r for _, r in call.receipts]}, indent=1) + "\n```",
            media_type="text/markdown"))


def _xyzw(pose: Sequence[float]) -> list[float]:
    w, x, y, z = pose[3:7]  # the harness writes [w, x, y, z]; Rerun takes [x, y, z, w]
    return [x, y, z, w]
