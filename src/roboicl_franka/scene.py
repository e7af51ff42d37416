"""Building robosuite 1.5.2 scenes for RoboICL: quiet import, fast renders, a placed camera, safe teardown.

Facts this module is built around (measured on this stack: robosuite 1.5.2, mujoco 3.3.7):

* robosuite logs five warnings on import and more on every ``make``; they are routed to our debug log.
* ``use_camera_obs=False`` + on-demand ``sim.render`` at decision points; MSAA off through the model
  XML (``<quality offsamples="0"/>``), shadows and reflections off in the scene flags: ~25 ms a view.
* robosuite never makes its EGL context current before rendering, and a dropped render context frees
  its GL objects by id in *whatever context is current* when the garbage collector gets to it. Both
  produce stale or garbage frames once a process holds a second scene. So every render makes its own
  context current, and ``release`` frees a context while it is current.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import sys
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from typing import Any

import numpy as np

from .tasks import CameraView, SceneConfig

log = logging.getLogger("roboicl.franka")

THIRD_PERSON_CAMERA = "third_person"
WRIST_CAMERA = "robot0_eye_in_hand"
ROBOT_ROOT_BODY = "robot0_base"
CONTROLLED_BODY = "gripper0_right_eef"
"""The Panda's grip point between the fingertips (it coincides with robosuite's grip site)."""
JOINT_NAMES = tuple(f"robot0_joint{i}" for i in range(1, 8))

BUILD_SEED = 0
_ROBOSUITE_LOGGER = "robosuite_logs"
_FRAME_GRADIENT_LIMIT = 20.0
"""Mean horizontal gradient above this is uninitialised noise (valid frames: about 1-3)."""
_FRAME_MIN_STD = 2.0
"""A frame whose pixels vary less than this is blank."""


class _ToDebug(logging.Filter):
    """Drops robosuite's routine records below ERROR from its console handler, keeping them at debug."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.ERROR:
            return True
        log.debug("robosuite: %s", record.getMessage())
        return False


@contextlib.contextmanager
def _silenced_stdio() -> Iterator[None]:
    # A few robosuite modules print instead of logging; keep those lines out of the user's console.
    devnull = open(os.devnull, "w")
    old_out, old_err = sys.stdout, sys.stderr
    sys.stdout = sys.stderr = devnull
    try:
        yield
    finally:
        sys.stdout, sys.stderr = old_out, old_err
        devnull.close()


def import_robosuite() -> Any:
    """``import robosuite`` with its import noise kept out of the console; sets ``MUJOCO_GL=egl`` if unset."""
    if "robosuite" in sys.modules:
        return sys.modules["robosuite"]
    if sys.platform.startswith("linux"):
        # Headless default; must be in place before mujoco is first imported.
        os.environ.setdefault("MUJOCO_GL", "egl")
    rs_logger = logging.getLogger(_ROBOSUITE_LOGGER)
    if not any(isinstance(f, _ToDebug) for f in rs_logger.filters):
        rs_logger.addFilter(_ToDebug())
    try:
        with warnings.catch_warnings(), _silenced_stdio():
            warnings.simplefilter("ignore")
            module = importlib.import_module("robosuite")
    except ImportError as exc:
        raise ImportError(
            f"embodiment=franka needs robosuite 1.5.2 ({exc}); install it with "
            "`pip install robosuite==1.5.2` (it is a dependency of roboicl)."
        ) from exc
    return module


def look_at_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo ``xyaxes`` (camera +X right, +Y up) for a camera at ``pos`` looking at ``target``."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.r_[right, up]


def camera_position(view: CameraView) -> np.ndarray:
    az, el = np.radians(view.azimuth_deg), np.radians(view.elevation_deg)
    offset = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.asarray(view.target, float) + view.distance * offset


_ENV_CLASSES: dict[tuple[str, CameraView], type] = {}


def _scene_class(env_name: str, view: CameraView) -> type:
    """A subclass of the robosuite environment whose model has MSAA off and our third-person camera."""
    key = (env_name, view)
    if key in _ENV_CLASSES:
        return _ENV_CLASSES[key]
    suite = import_robosuite()
    from robosuite.environments.base import REGISTERED_ENVS

    if env_name not in REGISTERED_ENVS:
        raise ValueError(f"robosuite has no environment {env_name!r}")
    base = REGISTERED_ENVS[env_name]
    pos = camera_position(view)
    xyaxes = look_at_xyaxes(pos, np.asarray(view.target, float))

    def _load_model(self: Any) -> None:
        base._load_model(self)
        root = self.model.root
        visual = root.find("visual")
        if visual is None:
            visual = ET.SubElement(root, "visual")
        quality = visual.find("quality")
        if quality is None:
            quality = ET.SubElement(visual, "quality")
        quality.set("offsamples", "0")
        ET.SubElement(
            root.find("worldbody"),
            "camera",
            name=THIRD_PERSON_CAMERA,
            pos=" ".join(f"{v:.5f}" for v in pos),
            xyaxes=" ".join(f"{v:.5f}" for v in xyaxes),
            fovy=f"{view.fovy_deg:g}",
        )

    # robosuite's metaclass registers every subclass by class name; a unique name keeps it apart.
    name = f"RoboICL{env_name}{len(_ENV_CLASSES)}"
    cls = type(name, (base,), {"_load_model": _load_model, "__module__": __name__})
    del suite
    _ENV_CLASSES[key] = cls
    return cls


def controller_config(kp: float, damping_ratio: float) -> dict[str, Any]:
    """BASIC composite controller with an absolute JOINT_POSITION arm (our IK gives the targets)."""
    import_robosuite()
    from robosuite.controllers import load_composite_controller_config

    with _silenced_stdio():
        cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    cfg["body_parts"] = {
        "right": {
            "type": "JOINT_POSITION",
            "input_type": "absolute",
            "impedance_mode": "fixed",
            "kp": float(kp),
            "damping_ratio": float(damping_ratio),
            # Absolute targets pass through unscaled; limits are enforced by the IK.
            "input_max": 10.0,
            "input_min": -10.0,
            "output_max": 10.0,
            "output_min": -10.0,
            "qpos_limits": None,
            "interpolation": None,
            "gripper": {"type": "GRIP"},
        }
    }
    return cfg


def build_env(scene: SceneConfig, *, kp: float, damping_ratio: float, control_hz: float,
              width: int, height: int) -> Any:
    """A fresh robosuite environment for ``scene``: soft resets, on-demand rendering, fast settings."""
    cls = _scene_class(scene.env_name, scene.view)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = cls(
            robots="Panda",
            controller_configs=controller_config(kp, damping_ratio),
            has_renderer=False,
            has_offscreen_renderer=True,
            use_camera_obs=False,
            render_camera=None,
            control_freq=control_hz,
            horizon=10**9,
            ignore_done=True,
            hard_reset=False,
            reward_shaping=False,
            # robosuite draws object sizes (Lift's cube) from env.rng while loading the model: a
            # fixed build seed makes every build, in every process, the same scene.
            seed=BUILD_SEED,
            **dict(scene.env_kwargs),
        )
    ctx = env.sim._render_context_offscreen
    ctx.gl_ctx.make_current()
    # Size the offscreen buffer once, for both cameras (a later, larger request would rebuild it).
    ctx.update_offscreen_size(max(width, ctx.con.offWidth), max(height, ctx.con.offHeight))
    _fast_flags(ctx)
    return env


def _fast_flags(ctx: Any) -> None:
    import mujoco

    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def render(env: Any, camera: str, width: int, height: int) -> np.ndarray:
    """One RGB frame, right way up, from ``camera``."""
    ctx = env.sim._render_context_offscreen
    ctx.gl_ctx.make_current()
    img = env.sim.render(width=width, height=height, camera_name=camera)
    # robosuite's IMAGE_CONVENTION is "opengl": row 0 is the bottom of the image.
    return np.ascontiguousarray(img[::-1])


def frame_problem(img: np.ndarray) -> str | None:
    """Why a rendered frame is unusable (uninitialised noise or blank), or ``None`` when it looks real."""
    arr = np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.size == 0:
        return f"wrong shape {arr.shape}"
    gradient = float(np.abs(np.diff(arr.astype(np.int16), axis=1)).mean())
    if gradient > _FRAME_GRADIENT_LIMIT:
        return f"noise (mean horizontal gradient {gradient:.1f} > {_FRAME_GRADIENT_LIMIT:g})"
    std = float(arr.std())
    if std < _FRAME_MIN_STD:
        return f"blank (pixel std {std:.2f})"
    return None


def release(env: Any) -> None:
    """Close ``env``, freeing its GL objects while its own context is current (see module docstring)."""
    sim = getattr(env, "sim", None)
    ctx = getattr(sim, "_render_context_offscreen", None) if sim is not None else None
    if ctx is not None:
        try:
            ctx.gl_ctx.make_current()
            ctx.con.free()
            ctx.gl_ctx.free()
        except Exception as exc:  # teardown must not mask the caller's own error
            log.debug("freeing a render context failed: %s", exc)
    try:
        env.close()
    except Exception as exc:
        log.debug("closing a robosuite environment failed: %s", exc)


__all__ = [
    "CONTROLLED_BODY",
    "JOINT_NAMES",
    "ROBOT_ROOT_BODY",
    "THIRD_PERSON_CAMERA",
    "WRIST_CAMERA",
    "build_env",
    "camera_position",
    "frame_problem",
    "import_robosuite",
    "look_at_xyaxes",
    "release",
    "render",
]
