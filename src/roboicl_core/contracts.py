"""The contracts plugins implement: runtime-checkable Protocols, no base classes required.

An embodiment, a model backend, a memory selector, a gate or a demonstration source is any object
with these attributes; ``isinstance(obj, Embodiment)`` checks the shape at registration time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from .types import (
    CameraCalibration,
    EmbodimentSpec,
    FloatArray,
    GateJudgment,
    IKResult,
    Interaction,
    JsonValue,
    ModelReply,
    Observation,
    Progress,
    ResultRow,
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


@dataclass(frozen=True)
class EpisodeInfo:
    """What a model backend may know about the episode it serves (no privileged state)."""

    task: TaskSpec
    spec: EmbodimentSpec
    horizon: int
    layout: int
    seed: int
    episode_id: str
    embodiment: Embodiment | None = None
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

    @property
    def label(self) -> str:
        """What results and trackers call this model: ``litellm:openai/gpt-4.1``, or the plugin's name."""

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


@dataclass(frozen=True)
class ActContext:
    """What ``roboicl_before_act`` may judge a chunk by, besides the chunk itself."""

    step: int
    spec: EmbodimentSpec
    state: RobotState
    observation: Observation
    dispatched_steps: int


@dataclass(frozen=True)
class EpisodeContext:
    """The episode ``roboicl_episode_start`` / ``roboicl_episode_end`` observe."""

    task: TaskSpec
    layout: int
    seed: int
    run_dir: str
    key: str
    settings: Any = None
    """The run's ``settings.RunSettings``."""


@dataclass(frozen=True)
class RunContext:
    """The finished suite ``roboicl_run_end`` observes."""

    run_dir: str
    settings: Any
    rows: Sequence[ResultRow]
    summary: Mapping[str, JsonValue]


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
    """A memory selector that says the most LIVE images its requests can hold: the one image-budget capability.

    Both image-budget checks consult exactly this (the pre-flight ``app.check_before_start`` and each
    episode's ``RequestBuilder.check_budget``): they tell the selector how many LIVE observation images a
    request has room for (``with_image_budget``; the image cap less TRAIN) and count what the selector it
    returns says (``max_images``). A selector without it is counted as two images per interaction it may
    show (``max_shown``) plus the current view.
    """

    def with_image_budget(self, images: int) -> MemorySelector:
        """This selector fitted to a request's room for ``images`` LIVE images (``self`` when the room changes
        nothing); the episode runs the selector it returns, whose ``max_images`` the checks count."""

    def max_images(self, slots: int) -> int:
        """The most LIVE observation images one request shows with ``slots`` memory slots, the current view included."""


@dataclass(frozen=True)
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
    arm_names: tuple[str, ...]
    """Arms in action-row order."""
    plan_rows: int
    """P: rows the act call predicted."""
    segment_index: int
    """Which segment of the plan ran last (0: the one the model call dispatched)."""
    reused_steps: int
    """Steps of this plan already run on the gate's approval."""
    plan_start_step: int
    """The step the plan's first segment started at."""
    max_translation_m: float
    max_rotation_rad: float
    """The per-step bounds the rows were validated against."""
    segment_tracking: Sequence[Mapping[str, Mapping[str, float]]] = ()
    """Per executed step of the last segment, each arm's tracking errors."""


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


class Registrar:
    """What ``roboicl_register(registrar)`` receives: one typed method per kind a plugin contributes.

    Each takes the name users select it by (``embodiment=<name>``) and its factory, which the core calls
    with that kind's options (as tox's ``add_run_env``); ``task`` takes a ``TaskSpec``, which carries its
    name and embodiment. ``roboicl_core.plugins`` makes one per plugin, so each entry is that plugin's.
    """

    def __init__(self, add: Callable[[str, str, object], None]) -> None:
        self._add = add  # (kind, name, factory or TaskSpec) into the registry, as this plugin's

    def _factory(self, kind: str, name: str, factory: Callable[..., object]) -> None:
        # Plugins are untyped code: a wrong call is refused here, naming the form that works.
        if not isinstance(name, str) or not name:
            raise TypeError(f"registrar.{kind}(name, factory): the name must be a non-empty str, got {name!r}")
        if not callable(factory):
            raise TypeError(f"registrar.{kind}({name!r}, factory): the factory must be callable, got {factory!r}")
        self._add(kind, name, factory)

    def embodiment(self, name: str, factory: Callable[..., Embodiment]) -> None:
        """An embodiment: ``factory(**embodiment options) -> Embodiment``."""
        self._factory("embodiment", name, factory)

    def task(self, spec: TaskSpec) -> None:
        """A task: a ``TaskSpec`` naming its embodiment (keyed by ``embodiment/name``)."""
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"registrar.task expects a TaskSpec, got {type(spec).__name__}")
        self._add("task", f"{spec.embodiment}/{spec.name}", spec)

    def model(self, name: str, factory: Callable[..., ModelBackend]) -> None:
        """A model backend: ``factory(**model options) -> ModelBackend``."""
        self._factory("model", name, factory)

    def memory(self, name: str, factory: Callable[..., MemorySelector]) -> None:
        """A memory selector: ``factory(**memory options) -> MemorySelector``."""
        self._factory("memory", name, factory)

    def gate(self, name: str, factory: Callable[..., Gate]) -> None:
        """An action-reuse gate: ``factory(**gate options) -> Gate``."""
        self._factory("gate", name, factory)

    def demo_source(self, name: str, factory: Callable[..., DemoSource]) -> None:
        """A demonstration source: ``factory(spec=, task=, embodiment=, count=, **demos options) -> DemoSource``."""
        self._factory("demo_source", name, factory)
