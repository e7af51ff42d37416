"""The contracts plugins implement: runtime-checkable Protocols, no base classes required.

An embodiment, a model backend, a memory selector, a gate or a demonstration source is any object
with these attributes; ``isinstance(obj, Embodiment)`` checks the shape at registration time.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Protocol, runtime_checkable

from .types import (
    CameraCalibration,
    EmbodimentSpec,
    FloatArray,
    GateJudgment,
    IKResult,
    Interaction,
    ModelReply,
    Observation,
    Progress,
    RobotState,
    TaskSpec,
)


@runtime_checkable
class Expert(Protocol):
    """A scripted privileged expert: plans the next rows from simulator state (never shown to a model)."""

    def reset(self) -> None:
        """Forget any plan state; called after every environment reset."""

    def plan(self, horizon: int) -> FloatArray:
        """The next ``horizon x d_a`` rows of world-frame increments and gripper targets."""


@runtime_checkable
class Embodiment(Protocol):
    """A robot (simulated or real) the executor drives one control step at a time."""

    spec: EmbodimentSpec

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        """Start an episode of ``task`` on a reproducible ``layout``; returns the rendered step-0 observation."""

    def observe(self, render: bool = True) -> Observation:
        """The current observation; images only when ``render`` (decision points)."""

    def joint_state(self) -> dict[str, FloatArray]:
        """Observed arm joint positions keyed by arm name."""

    def solve_ik(
        self, targets: Mapping[str, FloatArray], seed_q: Mapping[str, FloatArray]
    ) -> dict[str, IKResult]:
        """Joint targets for per-arm EE pose targets ``[x,y,z,qw,qx,qy,qz]``, seeded from ``seed_q``."""

    def apply(self, joint_targets: Mapping[str, FloatArray], grippers: Mapping[str, float]) -> None:
        """Execute one control step towards the joint targets and gripper targets."""

    def calibration(self) -> dict[str, CameraCalibration]:
        """Per-camera intrinsics/extrinsics (at least the head camera when the spec names one)."""

    def progress(self) -> Progress:
        """Privileged staged score of the current episode; never enters a request."""

    def expert(self) -> Expert:
        """The scripted privileged expert for the current task."""

    def close(self) -> None:
        """Release simulator and renderer resources."""


@dataclass
class EpisodeInfo:
    """What a model backend may know about the episode it serves (no privileged state)."""

    task: TaskSpec
    spec: EmbodimentSpec
    horizon: int
    layout: int
    seed: int
    episode_id: str
    embodiment: Any = None
    """The embodiment object; only privileged backends (``scripted``) may use it."""


class ModelUnavailableError(RuntimeError):
    """A backend could not produce any reply (retries exhausted, deterministic provider failure).

    The run stops; finished episodes are on disk and rerunning the same command resumes. Backends
    raise a subclass so the command line can report it in one line.
    """


@runtime_checkable
class ModelBackend(Protocol):
    """Answers a provider-neutral request with one ``act`` call (or a model-readable failure)."""

    name: str

    def start_episode(self, info: EpisodeInfo) -> None:
        """Called once before the first request of each episode."""

    def propose(self, request: Any) -> ModelReply:
        """One decision: the request is a ``roboicl_core.requests.Request``."""


@dataclass(frozen=True)
class MemorySelection:
    """Which committed interactions a request shows in full."""

    shown: tuple[int, ...]
    """Indices (into the committed list) rendered in full, in time order."""
    stable: tuple[int, ...] = ()
    """Subset of ``shown`` that stays fixed for the rest of the episode (cache-markable)."""


@runtime_checkable
class MemorySelector(Protocol):
    """A pure retention policy over committed LIVE interactions."""

    name: str

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        """The interactions to show in full at ``current_step``; the rest become gaps."""

    def max_shown(self, slots: int) -> int | None:
        """Upper bound on interactions shown in full (``None``: unbounded)."""


class _ReadAsMapping:
    """``context["key"]`` still works for one release (contexts were dicts), with a DeprecationWarning."""

    def __getitem__(self, key: str) -> Any:
        import warnings

        if key not in {f.name for f in fields(self)}:  # type: ignore[arg-type]
            raise KeyError(key)
        warnings.warn(f"{type(self).__name__}[{key!r}] is deprecated; read the attribute context.{key}",
                      DeprecationWarning, stacklevel=2)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        return getattr(self, key, default)

    def keys(self) -> list[str]:  # so dict(context) and {**context} keep working, with the warning
        return [f.name for f in fields(self)]  # type: ignore[arg-type]


@dataclass(frozen=True)
class ActContext(_ReadAsMapping):
    """What ``roboicl_before_act`` may judge a chunk by, besides the chunk itself."""

    step: int
    spec: EmbodimentSpec
    state: RobotState
    observation: Observation
    dispatched_steps: int


@dataclass(frozen=True)
class EpisodeContext(_ReadAsMapping):
    """The episode ``roboicl_episode_start`` / ``roboicl_episode_end`` observe."""

    task: TaskSpec
    layout: int
    seed: int
    run_dir: str
    key: str
    settings: Any = None
    """The run's ``settings.RunSettings``."""


@dataclass(frozen=True)
class RunContext(_ReadAsMapping):
    """The finished suite ``roboicl_run_end`` observes."""

    run_dir: str
    settings: Any
    rows: Sequence[Mapping[str, Any]]
    summary: Mapping[str, Any]


class Registrar(Protocol):
    """What ``roboicl_register(registrar)`` receives: one method per kind a plugin contributes.

    Each takes ``(name, factory)`` or, when the object carries its name (``obj.name``), ``(obj)``;
    ``task`` takes a ``TaskSpec``. ``roboicl_core.plugins.Registrar`` implements it.
    """

    def embodiment(self, *args: Any) -> None: ...
    def task(self, spec: TaskSpec) -> None: ...
    def model(self, *args: Any) -> None: ...
    def memory(self, *args: Any) -> None: ...
    def gate(self, *args: Any) -> None: ...
    def demo_source(self, *args: Any) -> None: ...


@runtime_checkable
class ImageBounded(Protocol):
    """A selector that knows the most LIVE observation images it can put in one request."""

    def max_images(self, slots: int) -> int:
        """Worst-case LIVE observation images with ``slots`` memory slots."""


@runtime_checkable
class PeriodicJoints(Protocol):
    """An embodiment whose joints wrap (continuous revolute joints): the continuity guard compares them mod 2π."""

    periodic_joints: Mapping[str, Sequence[bool]]
    """Per arm, one flag per joint in ``ArmSpec.joints`` order."""


@runtime_checkable
class Privileged(Protocol):
    """A model that reads simulator state (a scripted expert): its results are labelled privileged."""

    privileged: bool


@runtime_checkable
class ImageBudgeted(Protocol):
    """A selector that shapes its selection to the LIVE images a request has room for."""

    def with_image_budget(self, images: int) -> MemorySelector:
        """This selector, never showing more than ``images`` LIVE observation images."""


@dataclass
class GateContext:
    """Everything a gate may judge from: proprioception, tracking and the plan; never RGB."""

    state: RobotState
    latest_tracking: Mapping[str, Any]
    controller_events: Sequence[Mapping[str, Any]]
    """The segment's controller events as the receipt's JSON objects (``ControllerEvent.to_json()``); the episode
    loop asks a gate only after an event-free segment."""
    execution_note: str
    remaining_rows: FloatArray
    segment_length: int
    executed_rows: FloatArray
    step: int
    step_limit: int
    extra: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Gate(Protocol):
    """Approves or rejects executing the next plan segment without a model call."""

    name: str

    def judge(self, context: GateContext) -> GateJudgment:
        """A typed judgment on reusing the next segment."""


@runtime_checkable
class DemoSource(Protocol):
    """Yields recorded trajectories (our HDF5 store, robomimic HDF5, LeRobot datasets)."""

    name: str

    def trajectories(self) -> Iterator[Any]:
        """Recorded ``roboicl_core.demos.Trajectory`` objects."""
