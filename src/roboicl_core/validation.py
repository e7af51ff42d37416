"""Parsing and validating the model's ``act`` arguments: raw JSON text -> ``ActionChunk`` or a refusal.

``parse_act`` turns the model's raw ``act`` arguments into an ``ActionChunk`` or a zero-step
``InvalidActionReceipt`` whose detail says exactly what to fix; it never clips or rewrites a number,
because a silently changed action would make the receipt lie about what the model asked for. Each
stage (decoding the object, the note, the matrix, the per-step bounds) refuses with the first
problem it finds.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from .geometry import vector_norm
from .grammar import MAX_NOTE_CHARS, row_layout
from .types import ARM_ACTION_COLUMNS, ARM_ACTION_WIDTH, ActionChunk, EmbodimentSpec, FloatArray, InvalidActionReceipt

#: Arguments longer than this are refused unparsed; a 25 x 14 chunk with a full note is ~12k characters.
MAX_ARGUMENT_CHARS = 1_000_000
#: Norm bounds are compared with this slack so that a row computed to exactly the bound passes.
BOUND_TOLERANCE = 1e-6

ACT_FIELDS = ("actions", "execution_note")
_SHOWN_VIOLATIONS = 3


# --------------------------------------------------------------------------------------------------
# Parsing and validation
# --------------------------------------------------------------------------------------------------


class _DuplicateKey(ValueError):
    pass


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


def is_utf8_text(text: str) -> bool:
    """False for strings holding lone surrogates (JSON ``"\\ud800"``): they cannot be encoded to send."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _column_name(spec: EmbodimentSpec, column: int) -> str:
    arm = spec.arms[column // ARM_ACTION_WIDTH].name
    return f"{arm} {ARM_ACTION_COLUMNS[column % ARM_ACTION_WIDTH]}"


class _Refused(Exception):
    """A check of the act arguments failed; ``detail`` says what to fix."""

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


def parse_act(
    arguments: str, spec: EmbodimentSpec, horizon: int, observation_step: int
) -> ActionChunk | InvalidActionReceipt:
    """Validate raw ``act`` arguments against ``spec`` and the horizon ``H``; never raises on content.

    Accepts exactly ``{"actions": [H rows of d_a finite numbers], "execution_note": "<=400 chars"}``
    with grippers in ``[0, 1]`` and, per row and arm, translation and rotation-vector norms within
    ``spec``'s per-step bounds. Anything else returns an ``InvalidActionReceipt`` naming the first
    structural problem (or up to three bound violations).
    """
    shape = f"{horizon} rows of {spec.action_dim} numbers"
    try:
        payload = _payload(arguments, shape)
        note = _note(payload["execution_note"])
        rows = _rows(payload["actions"], spec, horizon, shape)
        _check_bounds(rows, spec)
    except _Refused as refused:
        return InvalidActionReceipt(observation_step=observation_step, detail=refused.detail)
    return ActionChunk(rows=rows, note=note)


def _payload(arguments: Any, shape: str) -> dict[str, Any]:
    """The decoded JSON object with exactly the fields actions and execution_note."""
    if isinstance(arguments, (bytes, bytearray)):
        try:
            arguments = arguments.decode("utf-8")
        except UnicodeDecodeError:
            raise _Refused("act arguments are not UTF-8 text; send one JSON object") from None
    if not isinstance(arguments, str):
        raise _Refused(f"act arguments must be a JSON string, got {type(arguments).__name__}")
    if len(arguments) > MAX_ARGUMENT_CHARS:
        raise _Refused(
            f"act arguments are {len(arguments)} characters, over the {MAX_ARGUMENT_CHARS} limit; "
            f"send only actions ({shape}) and a short execution_note"
        )
    if not is_utf8_text(arguments):
        raise _Refused("act arguments hold a lone UTF-16 surrogate, which is not text; send plain UTF-8 JSON")
    try:
        payload = json.loads(arguments, object_pairs_hook=_no_duplicates)
    except _DuplicateKey as exc:
        raise _Refused(f"field {exc.args[0]!r} appears more than once; give each field exactly once") from None
    except json.JSONDecodeError as exc:
        raise _Refused(
            f"act arguments are not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}); "
            'send one object {"actions": [[...], ...], "execution_note": "..."}'
        ) from None
    except RecursionError:
        raise _Refused(f"act arguments nest too deeply to parse; actions is a flat list of {shape}") from None
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        raise _Refused(f"act arguments could not be parsed as JSON ({str(exc)[:120]})") from None

    if not isinstance(payload, dict):
        raise _Refused(
            f"act arguments must be a JSON object with fields actions and execution_note, "
            f"got a JSON {_json_type(payload)}"
        )
    for name in ACT_FIELDS:
        if name not in payload:
            raise _Refused(f"missing field {name!r}; the act call needs both actions and execution_note")
    extra = [k for k in payload if k not in ACT_FIELDS]
    if extra:
        raise _Refused(f"unexpected field {extra[0]!r}; the only fields are actions and execution_note")
    return payload


def _note(note: Any) -> str:
    if not isinstance(note, str):
        raise _Refused(f"execution_note must be a string, got a JSON {_json_type(note)}")
    if len(note) > MAX_NOTE_CHARS:
        raise _Refused(f"execution_note has {len(note)} characters; the limit is {MAX_NOTE_CHARS}")
    if not is_utf8_text(note):
        # A lone \ud800-\udfff escape decodes to a string no request can carry to a provider.
        raise _Refused("execution_note holds a lone surrogate escape (\\ud800-\\udfff without its pair); "
                       "write the note as plain text")
    return note


def _rows(actions: Any, spec: EmbodimentSpec, horizon: int, shape: str) -> FloatArray:
    """The ``H x d_a`` matrix of finite numbers ``actions`` holds."""
    d_a = spec.action_dim
    if not isinstance(actions, list):
        raise _Refused(f"actions must be an array of {shape}, got a JSON {_json_type(actions)}")
    if len(actions) != horizon:
        raise _Refused(f"actions has {len(actions)} rows; it needs exactly {shape} (H={horizon})")
    rows = np.empty((horizon, d_a), dtype=float)
    for i, row in enumerate(actions):
        if not isinstance(row, list):
            raise _Refused(f"actions row {i} is a JSON {_json_type(row)}, not an array of {d_a} numbers")
        if len(row) != d_a:
            raise _Refused(
                f"actions row {i} has {len(row)} numbers; each row needs exactly {d_a} "
                f"({row_layout(spec)})"
            )
        for j, value in enumerate(row):
            # The place is named only when refusing: building it for every number cost a third of a parse.
            if isinstance(value, bool):
                raise _Refused(f"{_where(spec, i, j)} is a boolean; use a number")
            if not isinstance(value, (int, float)):
                raise _Refused(f"{_where(spec, i, j)} is a JSON {_json_type(value)}, not a number")
            try:
                number = float(value)
            except OverflowError:
                raise _Refused(f"{_where(spec, i, j)} is too large to be a number of metres or radians") from None
            if not math.isfinite(number):
                raise _Refused(f"{_where(spec, i, j)} is {number}; every number must be finite")
            rows[i, j] = number
    return rows


def _where(spec: EmbodimentSpec, i: int, j: int) -> str:
    return f"actions row {i} column {j} ({_column_name(spec, j)})"


def _check_bounds(rows: FloatArray, spec: EmbodimentSpec) -> None:
    """Grippers in [0, 1] and each arm's per-row translation and rotation norms within the spec's bounds."""
    problems: list[str] = []
    t_bound, r_bound = spec.max_translation_m, spec.max_rotation_rad
    for i in range(rows.shape[0]):
        for a, arm in enumerate(spec.arms):
            block = rows[i, spec.arm_slice(a)]
            gripper = block[6]
            if not 0.0 <= gripper <= 1.0:
                problems.append(f"actions row {i}: {arm.name} gripper {gripper:g} is outside [0, 1]")
            t = vector_norm(block[:3])
            if t > t_bound + BOUND_TOLERANCE:
                problems.append(
                    f"actions row {i}: {arm.name} translation norm {t:.6g} m exceeds the "
                    f"per-step bound {t_bound:g} m"
                )
            r = vector_norm(block[3:6])
            if r > r_bound + BOUND_TOLERANCE:
                problems.append(
                    f"actions row {i}: {arm.name} rotation norm {r:.6g} rad exceeds the "
                    f"per-step bound {r_bound:g} rad"
                )
    if problems:
        shown = "; ".join(problems[:_SHOWN_VIOLATIONS])
        more = f" (and {len(problems) - _SHOWN_VIOLATIONS} more)" if len(problems) > _SHOWN_VIOLATIONS else ""
        raise _Refused(
            f"{shown}{more}. Bounds are Euclidean norms of [{','.join(ARM_ACTION_COLUMNS[0:3])}] and "
            f"[{','.join(ARM_ACTION_COLUMNS[3:6])}] per arm per "
            "row; spread larger motions over more rows."
        )


__all__ = ["ACT_FIELDS", "BOUND_TOLERANCE", "MAX_ARGUMENT_CHARS", "is_utf8_text", "parse_act"]
