"""The run directory: atomic writes, provenance, and per-episode records of what was sent and done.

Layout of a run directory::

    config.yaml            resolved configuration          provenance.json  git revision, versions
    results.jsonl          one line per finished episode   results.json / results.csv / summary.md
    blobs/<sha256>.jpg     every request image, stored once (content-addressed)
    episodes/<key>/        requests/NNNN.json (as sent, images as blob references; after the first, a
                           delta against the previous request: read them with request_files), replies/NNNN.json,
                           receipts.jsonl, progress.jsonl, video.mp4 (camera mosaic at decision points)

Accounting lives beside decisions here and is never fed back to the model.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .grammar import ImagePart
from .request_files import compact
from .secrets import may_hold_secrets, scrub, secret_values
from .types import ARM_ACTION_COLUMNS, EmbodimentSpec, ImageArray, ModelReply, Observation, Progress

if TYPE_CHECKING:
    from imageio.core.format import Format




def atomic_write_text(path: str | os.PathLike[str], text: str, durable: bool = True) -> None:
    """Write ``text`` so that readers see the old file or the new one, never a torn one.

    ``durable=False`` skips the fsync: for files a crash makes worthless anyway (an unfinished
    episode's requests and replies are rewritten when the episode is run again). A character UTF-8
    cannot hold (a lone surrogate from a provider's ``\\udXXX`` escape) is written as ``?``, not raised.
    """
    _replace_with(Path(path), text, durable, "w", encoding="utf-8", errors="replace")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, durable: bool = True) -> None:
    """``atomic_write_text`` for bytes (image blobs)."""
    _replace_with(Path(path), data, durable, "wb")


def _replace_with(path: Path, content: str | bytes, durable: bool, mode: str, **kwargs: Any) -> None:
    """Write ``content`` to a temporary file beside ``path``, then rename it over ``path``."""
    # The temporary name is this process's and thread's own (one writer per run directory holds its
    # lock; blobs are content-addressed, so two writers of one write the same bytes), so a plain
    # open replaces mkstemp's random name and chmod: 105 -> 60 us a file.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with _open_making_parents(tmp, mode, **kwargs) as fh:
            fh.write(content)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _open_making_parents(path: Path, mode: str, **kwargs: Any) -> Any:
    """``open``, creating the parent directories when they are missing (the rare case: most writes go
    to an episode's directories, made when it starts, and a mkdir per write cost more than the write)."""
    try:
        return open(path, mode, **kwargs)
    except FileNotFoundError:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, mode, **kwargs)


def atomic_write_json(path: str | os.PathLike[str], data: Any, *, durable: bool = True, indent: int | None = 2,
                      secrets: Iterable[str] | None = None) -> None:
    atomic_write_text(path, scrubbed_json(data, secrets, indent=indent) + "\n", durable=durable)


def append_jsonl(path: str | os.PathLike[str], record: Any, durable: bool = True,
                 secrets: Iterable[str] | None = None) -> None:
    """Append one JSON line and force it to disk (a crash leaves at most a torn last line)."""
    path = Path(path)
    line = scrubbed_json(record, secrets) + "\n"
    with _open_making_parents(path, "a+b") as fh:
        _end_torn_line(fh)
        fh.write(line.encode("utf-8"))
        if durable:
            fh.flush()
            os.fsync(fh.fileno())


def _end_torn_line(fh: Any) -> None:
    """Make an append-mode file end at a line boundary before the next record is written.

    A crash mid-append leaves a final line without its newline. Appending there would glue the new
    record onto the fragment and both would be unreadable, so a fragment that does not parse is cut
    off, and one that parses (only the newline was lost) gets its newline: read_jsonl already counted it.
    """
    size = fh.seek(0, os.SEEK_END)
    if size == 0:
        return
    fh.seek(-1, os.SEEK_END)
    if fh.read(1) == b"\n":
        return
    fh.seek(0)
    data = fh.read()
    start = data.rfind(b"\n") + 1
    try:
        json.loads(data[start:])
    except (ValueError, RecursionError):
        fh.truncate(start)
        return
    fh.write(b"\n")


def read_jsonl(path: str | os.PathLike[str]) -> list[Any]:
    """Every complete JSON line; a torn final line from an interrupted write is ignored."""
    path = Path(path)
    if not path.is_file():  # missing, or a FIFO or device that would block the read
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def write_blobs(images: Sequence[ImagePart], blob_dir: str | os.PathLike[str], stored: set[str] | None = None) -> int:
    """Write each image as ``<sha256>.jpg`` unless present (atomic rename); returns files written.

    ``stored`` (updated in place) names blobs known to be in ``blob_dir`` already, so a caller that
    writes every request of an episode checks the disk once per image, not once per request.
    """
    root = Path(blob_dir)
    root.mkdir(parents=True, exist_ok=True)
    written = 0
    seen: set[str] = set() if stored is None else stored
    for img in images:
        if img.sha256 in seen:
            continue
        path = root / f"{img.sha256}.jpg"
        if path.exists():
            seen.add(img.sha256)
            continue
        atomic_write_bytes(path, img.jpeg, durable=False)
        seen.add(img.sha256)
        written += 1
    return written


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, bytes):
        return {"bytes": len(obj)}
    if hasattr(obj, "to_json"):
        return obj.to_json()
    if hasattr(obj, "__dict__"):
        return {k: v for k, v in vars(obj).items() if not k.startswith("_")}
    return repr(obj)


def scrubbed_json(data: Any, secrets: Iterable[str] | None = None, indent: int | None = None) -> str:
    """``data`` as JSON text (compact unless ``indent``), scrubbed as ``scrub`` does.

    Most records hold nothing to redact, so the text is written first and scrubbed structurally
    only when a credential key or a secret value shows in it: JSON escapes character by character,
    so a secret inside a string appears in the text as its own escaped form. The result is the
    text ``json.dumps(scrub(data))`` gives, at the cost of one dump instead of a walk of every
    number in a request.
    """
    values = [s for s in (secret_values() if secrets is None else secrets) if s]
    options: dict[str, Any] = {"indent": indent, "default": _json_default,
                               "separators": None if indent is not None else (",", ":")}
    text = json.dumps(data, **options)
    if may_hold_secrets(text, values):
        text = json.dumps(scrub(data, values), **options)
    return text


def provenance() -> dict[str, Any]:
    """Where a run came from: git revision, package versions, interpreter, machine."""
    root = Path(__file__).resolve().parent.parent
    rev = None
    dirty = None
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip() or None
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root, capture_output=True, text=True, timeout=5,
            ).stdout.strip()
        )
    except (OSError, subprocess.SubprocessError):
        pass
    versions: dict[str, str | None] = {}
    for dist in ("roboicl", "numpy", "mujoco", "robosuite", "pin", "litellm", "hydra-core", "pluggy",
                 "opencv-python", "h5py"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {
        "git_revision": rev,
        "git_dirty": dirty,
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "created_unix": time.time(),
        "argv": sys.argv,
    }


class RunDirectoryError(LookupError):
    """A run directory another process holds, or one that belongs to other settings."""


@contextlib.contextmanager
def run_directory_lock(run_dir: str | os.PathLike[str]) -> Iterator[None]:
    """Hold ``run_dir/.lock`` exclusively while a suite runs; a second process gets one clear error.

    ``fcntl.flock`` locks die with their process, so a killed run never leaves the directory locked;
    the holder's PID is written into the lock file only to name it in the error.
    """
    import fcntl

    path = Path(run_dir) / ".lock"
    handle = open(path, "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise RunDirectoryError(
                f"run directory {run_dir} is in use by process {holder}; wait for it to finish, or run "
                "with another hydra.run.dir (two runs in one directory would record episodes twice)."
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
    finally:
        handle.close()


def spec_document(spec: EmbodimentSpec, horizon: int, plan_rows: int, step_limit: int) -> dict[str, Any]:
    """What an episode ran with, as data (``episodes/<key>/spec.json``): readers such as the viewer
    take arms, row layout, bounds, cameras and state keys from here, never from the instruction text."""
    from .images import camera_offsets

    offsets = camera_offsets(spec)
    box = spec.workspace_box()
    return {
        "embodiment": spec.name,
        "arms": [{"name": a.name, "joints": list(a.joint_names), "state_prefix": a.state_prefix,
                  "row_columns": [spec.arm_slice(i).start, spec.arm_slice(i).stop]}
                 for i, a in enumerate(spec.arms)],
        "action_dim": spec.action_dim,
        "row_layout": list(ARM_ACTION_COLUMNS),
        "max_translation_m": spec.max_translation_m,
        "max_rotation_rad": spec.max_rotation_rad,
        "workspace_box": [list(map(float, corner)) for corner in box] if box is not None else None,
        "control_hz": spec.control_hz,
        "horizon": horizon,
        "plan_rows": plan_rows,
        "step_limit": step_limit,
        "cameras": [{"name": c.name, "width": c.width, "height": c.height, "role": c.role,
                     "tile_x": [offsets[c.name], offsets[c.name] + c.width]} for c in spec.cameras],
        "head_camera": spec.head_camera,
    }


def _overlay(frame: ImageArray, step: int, progress: dict[str, Any] | None) -> ImageArray:
    """The video frame with its step and privileged score in the top-left corner (the video only)."""
    import cv2

    score = f" | score {progress['score']:g}" if progress else ""
    text = f"step {step}{score}"
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1)
    cv2.rectangle(frame, (0, 0), (w + 12, h + base + 10), (0, 0, 0), thickness=-1)
    cv2.putText(frame, text, (6, h + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return np.ascontiguousarray(frame)


#: Act arguments this long are stored once per reply: where the provider's raw response repeats them,
#: ``SAME_AS_ARGUMENTS`` stands in (a 10^6-row invalid reply was a 74 MB file, twice its size).
ONCE_FROM_CHARS = 4096
SAME_AS_ARGUMENTS = "<roboicl: the act arguments, stored once as call.arguments>"


def _without_copies(raw: Any, arguments: str) -> Any:
    if isinstance(raw, str):
        return SAME_AS_ARGUMENTS if raw == arguments else raw
    if isinstance(raw, Mapping):
        return {k: _without_copies(v, arguments) for k, v in raw.items()}
    if isinstance(raw, (list, tuple)):
        return [_without_copies(v, arguments) for v in raw]
    return raw


class EpisodeArtifacts:
    """Records one episode's requests, replies, receipts, progress and video (an EpisodeRecorder)."""

    def __init__(self, run_dir: str | os.PathLike[str], key: str, spec: EmbodimentSpec,
                 video: bool = True, video_fps: float = 4.0, write_check: Callable[[], None] | None = None) -> None:
        # write_check runs before every write (a worker ends itself there once its driver is gone).
        self._check: Callable[[], None] = write_check or (lambda: None)
        self._check()
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / "episodes" / key
        self.blobs = self.run_dir / "blobs"
        # An interrupted earlier attempt of this episode is replaced, not mixed in.
        if self.dir.exists():
            import shutil

            shutil.rmtree(self.dir)
        (self.dir / "requests").mkdir(parents=True, exist_ok=True)
        (self.dir / "replies").mkdir(parents=True, exist_ok=True)
        self.blobs.mkdir(parents=True, exist_ok=True)
        self.spec = spec
        self.video = video
        self.video_fps = video_fps
        self._writer: Format.Writer | None = None
        self._frames = 0
        self._progress: list[dict[str, Any]] = []
        self._last_request: tuple[int, dict[str, Any]] | None = None
        # Read once: scanning the environment for credentials took 45 us of every per-call write.
        self._secrets = tuple(secret_values())
        self._blobs: set[str] = set()  # blobs this episode has written or found in blobs/

    # Per-call files are compact and not fsynced: an episode a crash interrupts is run again from
    # its start (its directory is replaced), so only results.jsonl has to survive a power cut.
    # Each request after an episode's first is stored as a delta against the previous one (see
    # request_files); request_files.read_requests gives them back as sent.
    def request(self, index: int, request: Any) -> None:
        self._check()
        write_blobs(request.images(), self.blobs, self._blobs)
        data = request.to_json()
        stored = compact(self._last_request, data)
        atomic_write_json(self.dir / "requests" / f"{index:04d}.json", stored, durable=False, indent=None,
                          secrets=self._secrets)
        self._last_request = (index, data)

    def reply(self, index: int, reply: ModelReply) -> None:
        self._check()
        raw = reply.raw
        if reply.call is not None and len(reply.call.arguments) >= ONCE_FROM_CHARS:
            raw = _without_copies(raw, reply.call.arguments)
        data = {
            "call": None
            if reply.call is None
            else {"call_id": reply.call.call_id, "arguments": reply.call.arguments,
                  "reasoning": list(reply.call.reasoning)},
            "error": reply.error,
            "usage": reply.usage.to_json(),
            "raw": raw,
        }
        atomic_write_json(self.dir / "replies" / f"{index:04d}.json", data, durable=False, indent=None,
                          secrets=self._secrets)

    def describe(self, spec: EmbodimentSpec, horizon: int, plan_rows: int, step_limit: int) -> None:
        self._check()
        atomic_write_json(self.dir / "spec.json", spec_document(spec, horizon, plan_rows, step_limit),
                          durable=False)

    def receipt(self, index: int, receipt: Mapping[str, Any], kind: str) -> None:
        self._check()
        append_jsonl(self.dir / "receipts.jsonl", {"call": index, "kind": kind, "receipt": receipt}, durable=False,
                     secrets=self._secrets)

    def step(self, step: int, progress: Progress) -> None:
        self._check()
        # Buffered: one fsync per episode, not per control step.
        self._progress.append(
            {"step": step, "score": progress.score, "stages": list(progress.stages),
             "success": progress.success}
        )

    def decision_frame(self, observation: Observation) -> None:
        self._check()
        if not self.video or not observation.images:
            return
        from .images import mosaic

        frame = _overlay(np.array(mosaic(observation.images, self.spec)), observation.step,
                         self._progress[-1] if self._progress else None)
        if self._writer is None:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(
                self.dir / "video.mp4", fps=self.video_fps, codec="libx264", quality=7,
                macro_block_size=16, ffmpeg_log_level="error",
            )
        self._writer.append_data(frame)
        self._frames += 1

    def close(self) -> None:
        self._check()
        if self._progress:
            lines = "".join(json.dumps(p, separators=(",", ":")) + "\n" for p in self._progress)
            atomic_write_text(self.dir / "progress.jsonl", lines)
            self._progress = []
        if self._writer is not None:
            self._writer.close()
            self._writer = None
