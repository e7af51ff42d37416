"""A request tells a policy that sees only its bytes what it needs, with the executor's own numbers.

Every built-in task's request is built as an episode builds it (the embodiment's reset, its head
calibration, ``RequestBuilder`` with the task's horizon and step limit) and its text (the
instructions and the task message) is read the way a policy would read it. Each statement is
found, its numbers parsed back out of the text and compared with what the simulator and the
executor do: the table height, the gripper's axes, the point the workspace box bounds and the
fingertip offset, the objects' sizes, the reach, the joint budget a row's translation and
rotation share, what a safety hold does, and the execution notes a gap keeps. The bimanual
checks build MuJoCo scenes in a few seconds; the Franka ones build every robosuite scene (slow).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from roboicl_core.grammar import TextPart, UserMessage, notice_text
from roboicl_core.horizon import horizon_for
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import ImageBudgetError, Request, RequestBuilder, check_image_budget
from roboicl_core.types import ActionChunk, TaskSpec
from tests.support import icl_helpers as h

#: Far-reach claims are tight to this (the IK walk moves in 5 mm steps, stated numbers round down).
REACH_SLACK_M = 0.02


# --------------------------------------------------------------------------------------------------
# Requests as the episode loop builds them
# --------------------------------------------------------------------------------------------------


def build_request(embodiment, task: TaskSpec, selector=None, interactions=(), current=None) -> Request:
    """The first request of an episode of ``task`` (episode._start's builder), or one over ``interactions``."""
    obs = embodiment.reset(task, 0, 0)
    spec = embodiment.spec
    calibration = embodiment.calibration().get(spec.head_camera) if spec.head_camera else None
    builder = RequestBuilder(
        spec, task, horizon_for(task.step_limit), train=None, runtime_calibration=calibration,
        selector=selector or SELECTORS["anchored"](), slots=25, max_steps=task.step_limit,
    )
    return builder.build(list(interactions), current or obs)


def request_text(request: Request) -> str:
    """The instructions and the task message: the fixed text a policy reads before any observation."""
    first = request.messages[0]
    assert isinstance(first, UserMessage)
    return request.instructions + "\n\n" + "\n".join(p.text for p in first.parts if isinstance(p, TextPart))


def number(pattern: str, text: str) -> float:
    found = re.search(pattern, text)
    assert found, f"{pattern!r} is not stated in:\n{text}"
    return float(found.group(1).replace("−", "-"))


@pytest.fixture(scope="module")
def bimanual():
    from roboicl_bimanual.embodiment import BimanualEmbodiment

    emb = BimanualEmbodiment(render=True)
    yield emb
    emb.close()


@pytest.fixture(scope="module")
def bimanual_texts(bimanual):
    from roboicl_bimanual.tasks import TASKS

    return {task.name: request_text(build_request(bimanual, task)) for task in TASKS}


@pytest.fixture(scope="module")
def franka():
    from roboicl_franka.embodiment import FrankaEmbodiment

    emb = FrankaEmbodiment(width=64, height=48)
    yield emb
    emb.close()


def _franka_tasks():
    from roboicl_franka.tasks import TASKS

    return list(TASKS.values())


# --------------------------------------------------------------------------------------------------
# Simulator measurements (privileged; what the text must agree with)
# --------------------------------------------------------------------------------------------------


def _geom_points(m, d, g):
    """World points bounding geom ``g``: a mesh's vertices, else the corners of its bounding box."""
    import mujoco

    R, p = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        mid = m.geom_dataid[g]
        local = m.mesh_vert[m.mesh_vertadr[mid]: m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    else:
        c, half = m.geom_aabb[g][:3], m.geom_aabb[g][3:]
        local = np.array([c + half * (2 * np.array(s) - 1) for s in np.ndindex(2, 2, 2)])
    return p + np.asarray(local) @ R.T


def _collides(m, g) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def _subtree(m, root: int) -> set[int]:
    out = set()
    for b in range(m.nbody):
        p = b
        while p > 0 and p != root:
            p = m.body_parentid[p]
        if p == root:
            out.add(b)
    return out


def _extent_in_body(m, d, body: str) -> np.ndarray:
    """Extents of a body's colliding geoms (its subtree) along the body's own axes."""
    import mujoco

    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    bodies = _subtree(m, root)
    R, p = d.xmat[root].reshape(3, 3), d.xpos[root]
    pts = np.vstack([(_geom_points(m, d, g) - p) @ R for g in range(m.ngeom)
                     if m.geom_bodyid[g] in bodies and _collides(m, g)])
    return pts.max(0) - pts.min(0)


def _finger_reach(m, d, hand_body: int, finger_geoms: list[int], axis: int) -> float:
    """How far the finger geoms reach from ``hand_body``'s origin along its local ``axis``."""
    R, p = d.xmat[hand_body].reshape(3, 3), d.xpos[hand_body]
    return max(float(((_geom_points(m, d, g) - p) @ R[:, axis]).max()) for g in finger_geoms)


def _walk(embodiment, arm: str, q, p, quat, direction, steps: int, step_m: float = 0.005):
    """Move a target from ``p`` along ``direction`` as the executor would: IK seeded from the last
    accepted joints, refused where the IK misses or a joint would jump past the continuity limit."""
    limit = embodiment.spec.max_joint_step_rad
    direction = np.asarray(direction, float)
    for _ in range(steps):
        target = np.r_[p + step_m * direction, quat]
        res = embodiment.solve_ik({arm: target}, {arm: q})[arm]
        if not res.success or float(np.max(np.abs(res.q - q))) > limit:
            return q, p
        q, p = res.q, target[:3]
    return q, p


def _reach_along(embodiment, arm: str, home, q0, z: float, direction) -> float:
    """The farthest point along ``direction`` (world x) the walk reaches at height ``z``, gripper as at the start."""
    quat = home[3:]
    rise = z - home[2]
    steps = max(1, math.ceil(abs(rise) / 0.005))
    qz, pz = _walk(embodiment, arm, q0, home[:3].copy(), quat, [0, 0, math.copysign(1.0, rise)], steps,
                   abs(rise) / steps)
    assert abs(pz[2] - z) < 1e-6, f"{arm}: the start height z={z} is itself out of reach"
    _, end = _walk(embodiment, arm, qz, pz, quat, direction, 400)
    return float(end[0])


# --------------------------------------------------------------------------------------------------
# Gaps keep every execution note (or say which they keep)
# --------------------------------------------------------------------------------------------------


def _gap_records(request: Request) -> list[dict]:
    out = []
    for m in request.messages:
        if isinstance(m, UserMessage):
            for p in m.parts:
                if isinstance(p, TextPart) and p.text.startswith("<TRAJECTORY_GAP>"):
                    out.append(json.loads(p.text[len("<TRAJECTORY_GAP>"): -len("</TRAJECTORY_GAP>")]))
    return out


def _main_job_like_request(gap_chunks=None):
    """H=5, T=200, B=5 (the main job's lift): at step 45 the chunks of [5, 35) are one gap."""
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 46, 5)), horizon=5)
    selector = SELECTORS["anchored"]() if gap_chunks is None else SELECTORS["anchored"](gap_chunks=gap_chunks)
    builder = RequestBuilder(spec, h.toy_task(spec, 200), 5, train=None, runtime_calibration=None,
                             selector=selector, slots=5, max_steps=200)
    return its, builder.build(its, its[-1].end_observation, [])


def test_a_gap_lists_every_omitted_chunk_with_its_note_verbatim_by_default():
    its, request = _main_job_like_request()
    (gap,) = [g for g in _gap_records(request) if g["omitted_action_interval"] == [5, 35]]
    omitted = [it for it in its if 5 <= it.start_step and it.end_step <= 35]
    assert len(omitted) == 6
    listed = gap["summary"]["chunks"]
    assert [c["action_interval"] for c in listed] == [[it.start_step, it.end_step] for it in omitted]
    assert [c["execution"]["execution_note"] for c in listed] == [it.execution_note for it in omitted]
    assert "earlier_chunks_not_listed" not in gap["summary"]
    assert ("A LIVE gap's summary lists every omitted chunk with its execution metadata and its "
            "execution_note verbatim.") in request.instructions
    assert "execution_note is kept verbatim when a chunk is summarised" not in request.instructions


def test_the_bounded_gap_listing_is_an_option_whose_instructions_say_what_it_keeps():
    its, request = _main_job_like_request(gap_chunks=3)
    (gap,) = [g for g in _gap_records(request) if g["omitted_action_interval"] == [5, 35]]
    summary = gap["summary"]
    assert summary["omitted_chunks"] == 6 and summary["earlier_chunks_not_listed"] == 3
    assert [c["execution"]["execution_note"] for c in summary["chunks"]] == ["note 20->25", "note 25->30", "note 30->35"]
    kept = number(r"A LIVE gap's summary lists only the latest (\d+) of its omitted chunks", request.instructions)
    assert kept == 3 == len(summary["chunks"])
    assert "the execution_note of each earlier chunk is not shown" in request.instructions


def test_the_memory_group_offers_the_gap_listing_and_refuses_a_bad_one():
    for name in ("anchored", "anchored_append", "first_recent", "full", "none"):
        assert SELECTORS[name]().gap_chunks is None
        assert SELECTORS[name](gap_chunks=4).gap_chunks == 4
        with pytest.raises(ValueError, match="memory.gap_chunks=-1 is not valid"):
            SELECTORS[name](gap_chunks=-1)
    budgeted = SELECTORS["anchored_append"](gap_chunks=2).with_image_budget(10)
    assert budgeted.gap_chunks == 2


# --------------------------------------------------------------------------------------------------
# Bimanual (MuJoCo): every task
# --------------------------------------------------------------------------------------------------


def test_bimanual_texts_state_the_table_height_the_scene_has(bimanual, bimanual_texts):
    m, d = bimanual._scene.model, bimanual._scene.data
    from roboicl_bimanual.scene import TABLE_GEOM

    g = m.geom(TABLE_GEOM).id
    top = float(d.geom_xpos[g][2] + m.geom_size[g][2])
    for name, text in bimanual_texts.items():
        assert number(r"the table top is z=([-0-9.]+)", text) == pytest.approx(top, abs=1e-9), name


def stated_axes(text: str, frame: str, closing_frame: str) -> tuple[int, int]:
    """The gripper's pointing and finger-closing axes a text states, as column indices of the EE rotation."""
    axes = re.search(rf"points along {frame} local \+([xyz]) axis .*? fingers close along {closing_frame} local "
                     r"([xyz]) axis", text)
    assert axes, f"the gripper's pointing and finger-closing axes are not stated in:\n{text}"
    pointing, closing = ("xyz".index(a) for a in axes.groups())
    return pointing, closing


def test_bimanual_texts_state_the_gripper_axes_the_arms_have(bimanual, bimanual_texts):
    from roboicl_bimanual.scene import ARMS, arm_prefix, link6

    text = next(iter(bimanual_texts.values()))
    pointing, closing = stated_axes(text, "link 6's", "link 6's")
    assert "at the start both grippers point straight down (world -z) and their fingers close along world y" in text
    sc = bimanual._scene
    m, d = sc.model, sc.data
    bimanual.reset(bimanual.task, 0, 0)
    for arm in ARMS:
        hand = m.body(link6(arm)).id
        R = d.xmat[hand].reshape(3, 3)
        fingers = [m.body(f"{arm_prefix(arm)}/{f}_link").id for f in ("left_finger", "right_finger")]
        # the fingers sit ahead of link 6 along the pointing axis and slide along the closing axis
        ahead = [(d.xpos[f] - d.xpos[hand]) @ R for f in fingers]
        assert all(int(np.argmax(np.abs(a))) == pointing and a[pointing] > 0 for a in ahead), arm
        slide = R.T @ (d.xpos[fingers[0]] - d.xpos[fingers[1]])
        assert int(np.argmax(np.abs(slide))) == closing, arm
        assert R[:, pointing] @ [0, 0, -1] > 0.99 and abs(R[:, closing] @ [0, 1, 0]) > 0.99, arm


def test_bimanual_texts_say_the_box_bounds_link_6_and_how_far_the_fingertips_reach(bimanual, bimanual_texts):
    from roboicl_bimanual.scene import ARMS, arm_prefix, link6

    sc = bimanual._scene
    m, d = sc.model, sc.data
    bimanual.reset(bimanual.task, 0, 0)
    for name, text in bimanual_texts.items():
        assert "The box bounds the controlled point (the position in ee_pose), not the fingertips" in text, name
        assert "the workspace box bounds link 6, not the fingertips" in text, name
        offset = number(r"The fingertips are ([0-9.]+) m from link 6 along the pointing axis", text)
        touch = number(r"they touch the table when link 6 is at z=([0-9.]+)", text)
        assert touch == pytest.approx(offset + number(r"the table top is z=([-0-9.]+)", text))
    for arm in ARMS:
        hand = m.body(link6(arm)).id
        fingers = [g for g in range(m.ngeom) if _collides(m, g)
                   and m.body(int(m.geom_bodyid[g])).name.startswith(f"{arm_prefix(arm)}/") and "finger" in
                   m.body(int(m.geom_bodyid[g])).name]
        assert _finger_reach(m, d, hand, fingers, 0) == pytest.approx(offset, abs=0.01), arm


def _cm(metres: float) -> str:
    return f"{round(metres * 100, 2):g}"


def _expected_size(obj) -> str:
    """An object's size as a reader must find it, worked out from its ``ObjectDef`` (half extents)."""
    from roboicl_bimanual.objects import BOTTLE_CAP, BOTTLE_NECK, CUP_KNOB

    s = [_cm(2 * v) for v in obj.size]
    if obj.kind == "box":
        return f"{s[0]} × {s[1]} × {s[2]} cm"
    if obj.kind == "cylinder":
        return f"{s[0]} cm across, {s[1]} cm tall"
    if obj.kind == "bottle":
        return f"{s[0]} cm across, {_cm(2 * (obj.size[1] + BOTTLE_NECK[1] + BOTTLE_CAP[1]))} cm long"
    if obj.kind == "cup":
        return f"{s[0]} cm across, {s[1]} cm tall, with a knob {_cm(2 * CUP_KNOB[0])} cm"
    if obj.kind == "bin":
        return f"{s[0]} × {s[1]} cm inside"
    assert obj.kind == "socket", obj.kind
    return f"{s[0]} cm long with a {s[1]} cm square opening"


def test_bimanual_texts_give_every_objects_size_as_the_scene_builds_it(bimanual_texts, bimanual):
    from roboicl_bimanual.suite import SCENES

    for name, text in bimanual_texts.items():
        for obj in SCENES[name].objects:
            expected = _expected_size(obj)
            found = re.search(re.escape(obj.label) + r"[^;.]*?: ([^;]*)", text)
            assert found and expected in found.group(1), f"{name}: {obj.label} is not given as {expected!r}"
    # and the scene is built from those sizes: a box object's geom is its ObjectDef's half extents
    bimanual.reset(next(t for t in _bimanual_tasks() if t.name == "pick_by_language"), 0, 0)
    m = bimanual._scene.model
    assert list(m.geom("red_cube_g0").size) == pytest.approx(list(SCENES["pick_by_language"].object("red_cube").size))


def _bimanual_tasks():
    from roboicl_bimanual.tasks import TASKS

    return TASKS


def test_bimanual_texts_state_how_far_across_each_arm_reaches(bimanual, bimanual_texts):
    text = next(iter(bimanual_texts.values()))
    found = re.search(r"up to x=\+([0-9.]+) at z=([0-9.]+) and x=\+([0-9.]+) at z=([0-9.]+), the right arm's "
                      r"down to x=-([0-9.]+) and x=-([0-9.]+)", text)
    assert found, "the bimanual reach is not stated"
    low_x, low_z, high_x, high_z, right_low, right_high = map(float, found.groups())
    assert (right_low, right_high) == (low_x, high_x)
    bimanual.reset(bimanual.task, 0, 0)
    obs = bimanual.observe(render=False)
    q0 = bimanual.joint_state()
    for arm, sign in (("left", 1.0), ("right", -1.0)):
        home = np.asarray(obs.state.arms[arm].ee_pose, float)
        for z, stated in ((low_z, low_x), (high_z, high_x)):
            reached = sign * _reach_along(bimanual, arm, home, q0[arm], z, [sign, 0, 0])
            assert stated <= reached < stated + REACH_SLACK_M, (arm, z, stated, reached)
    assert f"although the box spans x {bimanual.spec.workspace_low[0]:g}..{bimanual.spec.workspace_high[0]:g}" in text


def test_a_row_inside_both_bounds_can_exceed_the_joint_budget_and_the_text_says_so(bimanual, bimanual_texts):
    from roboicl_core.execution import Executor

    spec = bimanual.spec
    limit = spec.max_joint_step_rad
    for name, text in bimanual_texts.items():
        assert number(r"within one row they share this ([0-9.]+) rad joint budget", text) == limit, name
    # the row: 0.85 of the translation bound and 0.71 of the rotation bound, refused on a wrist joint
    refused = []
    for ty in (-1.0, 1.0):
        for rz in (-1.0, 1.0):
            obs = bimanual.reset(bimanual.task, 0, 0)
            row = np.zeros(spec.action_dim)
            row[1], row[5], row[6], row[13] = 0.85 * spec.max_translation_m * ty, 0.71 * spec.max_rotation_rad * rz, 1, 1
            receipt = Executor(bimanual, spec, 5).execute(ActionChunk(np.tile(row, (5, 1)), "both"), obs).receipt
            events = receipt.controller_events or []
            if receipt.executed_steps == 0 and events and events[0].type == "action_rejected_ik_continuity":
                refused.append(events[0].violations[0])
    assert refused and all(v["max_current_delta_rad"] > limit for v in refused), refused


def test_no_core_text_tells_two_arms_not_to_cross(bimanual_texts):
    for name, text in bimanual_texts.items():
        assert "cross the arms" not in text and "its own part of the workspace" not in text, name


def _hold_drifts(embodiment, task, speed: float, holds: int = 3) -> list[float]:
    """How far the EE moves from the observation a hold starts at, after each of ``holds`` holds that
    follow a chunk driving every arm down at ``speed`` times the translation bound."""
    from roboicl_core.execution import Executor

    spec = embodiment.spec.for_task(task)
    obs = embodiment.reset(task, 0, 0)
    executor = Executor(embodiment, spec, 5)
    row = np.zeros(spec.action_dim)
    for a in range(len(spec.arms)):
        row[spec.arm_slice(a).start + 2] = -speed * spec.max_translation_m
        row[spec.arm_slice(a).start + 6] = 1.0
    if speed:
        obs = executor.execute(ActionChunk(np.tile(row, (3, 1)), "down"), obs).observation

    def ee(o):
        return np.array([o.state.arms[a.name].ee_pose[:3] for a in spec.arms])

    start, out = ee(obs), []
    for _ in range(holds):
        obs = executor.safety_hold(obs).observation
        out.append(float(np.linalg.norm(ee(obs) - start, axis=1).max()))
    return out


def _check_hold(embodiment, task, text):
    from roboicl_core.grammar import HOLD_ARM_TARGETS, HOLD_EFFECT

    bound = embodiment.spec.for_task(task).max_translation_m
    assert f"it commands {HOLD_ARM_TARGETS}. {HOLD_EFFECT} ({bound:g} m)." in text
    assert "holds the arm for one step and says why" not in text
    assert max(_hold_drifts(embodiment, task, 0.0)) <= 0.001  # at rest: it stays where it is
    moving = _hold_drifts(embodiment, task, 0.95)
    assert max(moving) < bound, moving  # moving: it comes to rest within one step's bound, hold after hold


def test_a_bimanual_hold_does_what_the_text_says(bimanual, bimanual_texts):
    task = bimanual.task
    _check_hold(bimanual, task, bimanual_texts[task.name])


# --------------------------------------------------------------------------------------------------
# Franka (robosuite): every task, slow
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def franka_texts(franka):
    return {t.spec.name: request_text(build_request(franka, t.spec)) for t in _franka_tasks()}


def _franka_env(franka, name):
    from roboicl_franka.tasks import TASKS

    franka.reset(TASKS[name].spec, 0, 0)
    return franka.env, franka.env.sim.model._model, franka.env.sim.data._data


def _surface_z(env, m, d, name) -> float:
    """The height objects rest on: robosuite's table top, or the PickPlace bins' floor."""
    import mujoco

    if name == "pick_place_can":
        bin1 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "bin1")
        tops = [float(d.geom_xpos[g][2] + m.geom_size[g][2]) for g in range(m.ngeom)
                if m.geom_bodyid[g] == bin1 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX and _collides(m, g)]
        return min(tops)
    return float(env.model.mujoco_arena.table_offset[2])


def _sizes(text: str) -> dict[str, list[float]]:
    found = re.search(r"Object sizes: (.*?)\.(?: |$)", text)
    assert found, f"no object sizes in:\n{text}"
    out = {}
    for entry in found.group(1).split("; "):
        label, _, dims = entry.partition(": ")
        out[label] = [float(v) / 100 for v in re.findall(r"([0-9.]+) cm", dims.replace(" × ", " cm "))]
    return out


def _franka_measured_sizes(env, m, d, name) -> dict[str, list[float]]:
    import mujoco

    if name == "lift":
        return {"red cube": [2 * v for v in env.cube.size]}
    if name == "stack":
        return {"red cube": [2 * v for v in env.cubeA.size], "green cube": [2 * v for v in env.cubeB.size]}
    if name == "pick_place_can":
        can = _extent_in_body(m, d, "Can_main")
        bins = [float(v) for v in env.bin_size[:2]]
        return {"soda can": [float(can[0]), float(can[2])], "each bin (inside)": bins,
                "each compartment of the target bin": [v / 2 for v in bins]}
    if name == "nut_assembly_square":
        return {"square nut with its handle": list(_extent_in_body(m, d, "SquareNut_main")),
                "square peg (cross-section)": list(_extent_in_body(m, d, "peg1")[:2])}
    geom = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for n, g in (("door panel", "Door_panel"),
                                                                               ("lever handle", "Door_handle"))}
    return {n: [2 * float(v) for v in m.geom_size[g]] for n, g in geom.items()}


@pytest.mark.slow
def test_franka_texts_state_the_surface_height_and_sizes_robosuite_builds(franka, franka_texts):
    for name, text in franka_texts.items():
        env, m, d = _franka_env(franka, name)
        stated = number(r"The (?:table top is|bin floors are) at z = ([0-9.]+)\.", text)
        assert stated == pytest.approx(_surface_z(env, m, d, name), abs=0.0051), name
        sizes, measured = _sizes(text), _franka_measured_sizes(env, m, d, name)
        assert set(sizes) == set(measured), name
        for label, dims in measured.items():
            assert sizes[label] == pytest.approx(dims, abs=0.0006), (name, label)


@pytest.mark.slow
def test_franka_texts_state_the_gripper_axes_and_the_fingertip_offset(franka, franka_texts):
    import mujoco

    from roboicl_franka.scene import CONTROLLED_BODY

    text = next(iter(franka_texts.values()))
    pointing, closing = stated_axes(text, "the grip frame's", "its")
    assert "at the start the gripper points straight down and the fingers close along world y" in text
    assert "The box bounds the controlled point (the position in ee_pose), not the fingertips" in text
    offset = number(r"The fingertips reach ([0-9.]+) m past the grip point along the pointing axis", text)
    env, m, d = _franka_env(franka, "lift")
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, CONTROLLED_BODY)
    R = d.xmat[hand].reshape(3, 3)
    fingers = [g for g in range(m.ngeom) if _collides(m, g)
               and "finger" in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "")]
    assert _finger_reach(m, d, hand, fingers, pointing) == pytest.approx(offset, abs=0.001)
    pads = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"gripper0_right_finger{i}_pad_collision") for i in (1, 2)]
    between = R.T @ (d.geom_xpos[pads[0]] - d.geom_xpos[pads[1]])
    assert int(np.argmax(np.abs(between))) == closing
    assert R[:, pointing] @ [0, 0, -1] > 0.99 and abs(R[:, closing] @ [0, 1, 0]) > 0.99


@pytest.mark.slow
def test_franka_texts_state_the_reach_the_ik_has_at_every_height(franka, franka_texts):
    for name, text in franka_texts.items():
        found = re.search(r"the grip point reaches x = ([-0-9.]+) to ([-0-9.]+) straight ahead of its start position "
                          r"at every height from the (?:table top|bin floors) to z = ([0-9.]+)", text)
        assert found, f"{name}: the reach is not stated"
        near, far, top = map(float, found.groups())
        env, m, d = _franka_env(franka, name)
        obs = franka.observe(render=False)
        home = np.asarray(obs.state.arms["arm"].ee_pose, float)
        q0 = franka.joint_state()["arm"]
        bottom = _surface_z(env, m, d, name)
        heights = np.arange(bottom, top + 1e-9, 0.05)
        farthest = [_reach_along(franka, "arm", home, q0, z, [1, 0, 0]) for z in heights]
        nearest = [_reach_along(franka, "arm", home, q0, z, [-1, 0, 0]) for z in heights]
        assert min(farthest) >= far and max(nearest) <= near, (name, farthest, nearest)
        assert farthest[0] < far + REACH_SLACK_M, (name, farthest)  # at the surface it stops there
        assert far < franka.spec.workspace_high[0]  # smaller than the box, which the text says


@pytest.mark.slow
def test_a_franka_hold_does_what_the_text_says(franka, franka_texts):
    from roboicl_franka.tasks import TASKS

    _check_hold(franka, TASKS["lift"].spec, franka_texts["lift"])


@pytest.mark.slow
def test_every_franka_text_says_translation_and_rotation_share_the_joint_budget(franka, franka_texts):
    for name, text in franka_texts.items():
        assert number(r"within one row they share this ([0-9.]+) rad joint budget", text) == \
            franka.spec.max_joint_step_rad, name


# --------------------------------------------------------------------------------------------------
# Cosmetics a policy still reads
# --------------------------------------------------------------------------------------------------


def test_train_rows_states_and_receipts_print_no_negative_zero():
    from roboicl_core.demos import build_train_bundle
    from roboicl_core.requests import message_json
    from roboicl_core.types import ArmState, RobotState

    spec = h.bimanual_spec()
    traj = h.trajectory(spec, 30, source_id="neg-zero")
    # tiny negative joint angles and pose numbers round to -0.0; rows between equal poses are -0.0 too
    traj.states[:] = [RobotState({n: ArmState(joints=np.where(np.arange(a.joints.size) == 0, -1e-9, a.joints),
                                              gripper=a.gripper, ee_pose=np.r_[-1e-9, a.ee_pose[1:]])
                                  for n, a in s.arms.items()}) for s in traj.states]
    bundle = build_train_bundle([traj], spec, 5, 3)
    builder = RequestBuilder(spec, h.toy_task(spec, 40), 5, train=bundle, runtime_calibration=None,
                             selector=SELECTORS["anchored"](), slots=2, max_steps=40)
    request = builder.build([], h.observation(spec, 0), [])
    text = json.dumps([message_json(m) for m in request.messages], ensure_ascii=False)
    assert "-1e-09" not in text
    for m in request.messages:
        body = m.arguments if hasattr(m, "arguments") else getattr(m, "output", None)
        if body is None:
            body = "".join(p.text for p in m.parts if isinstance(p, TextPart))
        assert not re.search(r"-0\.0(?![0-9])", body), body[:300]


def test_the_zero_shot_image_budget_message_does_not_name_demonstration_windows():
    with pytest.raises(ImageBudgetError) as refused:
        check_image_budget(shots=0, blocks_per_demo=12, slots=30, image_cap=50, max_shown=30)
    message = str(refused.value)
    assert "J=" not in message and "blocks_per_demo" not in message and "memory_slots (B)" in message
    with pytest.raises(ImageBudgetError, match=r"K=1 demonstrations x J=12.*blocks_per_demo \(J\)"):
        check_image_budget(shots=1, blocks_per_demo=12, slots=30, image_cap=50, max_shown=30)


def test_notices_are_json_a_reader_can_read():
    from roboicl_core.receipts import NoCallReceipt, SafetyHoldReceipt

    hold = SafetyHoldReceipt.after(5, "3 proposals refused", [{"error": "invalid_action_tensor",
                                                                "detail": "row 0: norm 0.04 m > 0.025 m — too far"}])
    for notice in (hold, NoCallReceipt(5, "the reply held text “I cannot” and no call")):
        text = notice_text(notice)
        assert json.loads(text) == notice.to_json()
        assert "\\u" not in text and ("—" in text or "“" in text)
