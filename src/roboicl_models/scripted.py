"""``model=scripted``: the task's privileged scripted expert answering through the act tool.

It is the offline default so that ``python -m roboicl_core`` runs on a fresh machine without keys.
Its replies go through the same parsing, validation, execution and receipts as a real model's; its
results are labelled privileged because the expert reads simulator state a VLM never sees.
Optional noise, drift and latency emulate an imperfect, slow policy for memory and gate studies.
``noise_kind`` says where the noise enters: ``call`` (default) aims each call's chunk with one
Gaussian target error of ``noise_m`` per axis, as a VLM misjudges where the object is while writing
smooth rows; ``target`` gives every row's target its own error; ``row`` adds it to every increment,
so targets random-walk along the chunk (std ``noise_m * sqrt(k)`` at row k).

With ``attentive`` (on by default when ``noise_m > 0``) it also uses the feedback channel a VLM has,
exactly as the instructions tell a model to: it reads the receipt of its previous call from the
request and, after a continuity refusal, scales its rows to the receipt's
``largest_admissible_scale`` (recovering by x1.5 per clean call); after a workspace or reach refusal
it keeps every accumulated target inside the workspace box the instructions state. Its targets still
come from privileged state; only the corrections come through the receipts.
"""

from __future__ import annotations

import json
import time

import numpy as np

from roboicl_core import hookimpl
from roboicl_core.contracts import EpisodeInfo
from roboicl_core.grammar import MAX_NOTE_CHARS, ToolResult
from roboicl_core.prompt_cache import PrefixCacheEstimate
from roboicl_core.types import ActCall, ModelReply, Usage

#: Margin kept inside the stated workspace box once a workspace refusal was read (metres).
WORKSPACE_MARGIN_M = 0.005
#: How ``noise_m`` enters a chunk (see ``ScriptedModel._noise``).
NOISE_KINDS = ("row", "target", "call")
#: Smallest row scale an attentive model falls back to.
MIN_SCALE = 0.1


def _within_bound(steps: np.ndarray, bound: float) -> np.ndarray:
    """Translation rows scaled down, each just inside the per-step ``bound`` (longer ones only)."""
    norms = np.linalg.norm(steps, axis=1, keepdims=True)
    return steps * np.minimum(1.0, bound * 0.999 / np.maximum(norms, 1e-12))


class ScriptedModel:
    """Offline default: the task's privileged scripted expert answering through the same act tool.

    Options:
        noise_m: std of the Gaussian translation noise per axis (metres)
        drift_m: constant per-step translation bias (metres)
        latency_s: simulated thinking time per call (sleep)
        seed: seed of the noise
        attentive: read receipts and correct as the instructions say (null: on when noise_m > 0)
        noise_kind: where the noise enters: call (one aim error per chunk), target (each row's target), row (each increment)
    """

    name = "scripted"
    privileged = True

    @property
    def label(self) -> str:
        """The model as results name it: the plugin's name (no variants to tell apart)."""
        return self.name

    def __init__(self, noise_m: float = 0.0, drift_m: float = 0.0, latency_s: float = 0.0,
                 seed: int = 0, attentive: bool | None = None, noise_kind: str = "call") -> None:
        if noise_m < 0 or drift_m < 0 or latency_s < 0:
            raise ValueError("model.noise_m, model.drift_m and model.latency_s must be >= 0")
        if noise_kind not in NOISE_KINDS:
            raise ValueError(f"model.noise_kind={noise_kind!r}; use one of {', '.join(NOISE_KINDS)}")
        self.noise_kind = noise_kind
        if attentive is not None and not isinstance(attentive, bool):
            raise ValueError(f"model.attentive={attentive!r}; use true, false or null (on when noise_m > 0)")
        self.attentive = bool(noise_m > 0) if attentive is None else attentive
        self.noise_m = float(noise_m)
        self.drift_m = float(drift_m)
        self.latency_s = float(latency_s)
        self.seed = int(seed)
        self._info: EpisodeInfo | None = None
        self._expert = None
        self._rng = np.random.default_rng(seed)
        self._drift_dir: np.ndarray | None = None
        self._calls = 0
        self._cache = PrefixCacheEstimate()

    def start_episode(self, info: EpisodeInfo) -> None:
        if info.embodiment is None or not hasattr(info.embodiment, "expert"):
            raise RuntimeError(
                "model=scripted needs an embodiment with a scripted expert (expert()); "
                "pick model=litellm for embodiments without one."
            )
        self._info = info
        self._expert = info.embodiment.expert()
        self._expert.reset()
        self._rng = np.random.default_rng([self.seed, info.layout, info.seed])
        d = self._rng.normal(size=3)
        self._drift_dir = d / np.linalg.norm(d)
        self._calls = 0
        self._scale = 1.0
        self._keep_inside = False
        self._last_call_id: str | None = None

    def _perturb(self, rows: np.ndarray) -> np.ndarray:
        spec = self._info.spec
        rows = np.array(rows, dtype=float)
        if not (self.noise_m or self.drift_m):
            return rows
        for i in range(len(spec.arms)):
            sl = spec.arm_slice(i)
            t = rows[:, sl][:, :3]
            t = t + self._noise(t.shape) + self.drift_m * self._drift_dir
            # An imperfect policy still answers inside the published bounds.
            rows[:, sl.start : sl.start + 3] = _within_bound(t, spec.max_translation_m)
        return rows

    def _noise(self, shape: tuple[int, int]) -> np.ndarray:
        """Translation noise added to a chunk's increments, by ``noise_kind``."""
        e = self._rng.normal(scale=self.noise_m, size=shape)
        if self.noise_kind == "row":  # on every increment: targets random-walk along the chunk
            return e
        if self.noise_kind == "target":  # on every row's target: errors do not accumulate
            return np.diff(e, axis=0, prepend=np.zeros((1, shape[1])))
        out = np.zeros(shape)  # "call": one target error per call, the rest of the chunk smooth
        out[0] = e[0]
        return out

    # ---------------------------------------------------------------------------------------------
    # Reading receipts (the same channel a VLM has)
    # ---------------------------------------------------------------------------------------------

    def _previous_receipt(self, request) -> dict | None:
        if self._last_call_id is None:
            return None
        for message in reversed(getattr(request, "messages", ())):
            if isinstance(message, ToolResult) and message.call_id == self._last_call_id:
                try:
                    doc = json.loads(message.output)
                except ValueError:
                    return None
                return doc if isinstance(doc, dict) else None
        return None

    def _read(self, receipt: dict | None) -> None:
        if receipt is None:
            return
        events = receipt.get("controller_events") or []
        kinds = {e.get("type") for e in events if isinstance(e, dict)}
        if "action_rejected_ik_continuity" in kinds:
            scales = [v.get("largest_admissible_scale") for e in events if isinstance(e, dict)
                      for v in e.get("violations") or [] if isinstance(v, dict)]
            scales = [float(x) for x in scales if isinstance(x, (int, float))]
            factor = min(scales) if scales else 0.5
            # 0 means even holding still jumped: the arm lags, so move gently while it catches up.
            self._scale = max(MIN_SCALE, 0.9 * factor * self._scale if factor > 0 else 0.5 * self._scale)
        elif receipt.get("executed_steps", 0) and not events:
            self._scale = min(1.0, self._scale * 1.5)
        if kinds & {"action_rejected_workspace", "action_rejected_unreachable"}:
            self._keep_inside = True

    def _inside(self, rows: np.ndarray) -> np.ndarray:
        """Rows whose accumulated targets stay inside the stated box, each row within the bound."""
        spec = self._info.spec
        box = spec.workspace_box()
        if box is None:
            return rows
        lo, hi = box[0] + WORKSPACE_MARGIN_M, box[1] - WORKSPACE_MARGIN_M
        state = self._info.embodiment.observe(render=False).state
        rows = np.array(rows, dtype=float)
        for i, arm in enumerate(spec.arms):
            sl = spec.arm_slice(i)
            start = np.asarray(state.arms[arm.name].ee_pose[:3], float)
            path = start + np.cumsum(rows[:, sl.start : sl.start + 3], axis=0)
            clipped = np.clip(path, lo, hi)
            # The executor accumulates from the observed pose, which may itself lie outside the box
            # (pushed by a contact or lag): the first row then steps back inside.
            previous = np.vstack([start[None], clipped[:-1]])
            rows[:, sl.start : sl.start + 3] = _within_bound(clipped - previous, spec.max_translation_m)
        return rows

    def _attend(self, rows: np.ndarray) -> np.ndarray:
        spec = self._info.spec
        rows = np.array(rows, dtype=float)
        if self._scale < 1.0:
            for i in range(len(spec.arms)):
                sl = spec.arm_slice(i)
                rows[:, sl.start : sl.start + 6] *= self._scale
        if self._keep_inside:
            rows = self._inside(rows)
        return rows

    def propose(self, request) -> ModelReply:
        if self._info is None:
            raise RuntimeError("start_episode() must be called before propose()")
        t0 = time.perf_counter()
        if self.latency_s:
            time.sleep(self.latency_s)
        rows = self._perturb(self._expert.plan(self._info.horizon))
        if self.attentive:
            self._read(self._previous_receipt(request))
            rows = self._attend(rows)
        note = str(getattr(self._expert, "note", "") or "scripted expert plan")[:MAX_NOTE_CHARS]
        arguments = json.dumps(
            {"actions": np.round(rows, 6).tolist(), "execution_note": note}, separators=(",", ":")
        )
        tokens_in = int(request.estimated_tokens)
        # What a caching provider could serve: the longest prefix this request shares with one
        # already sent (the previous call, earlier episodes' first calls), in OpenAI's granularity.
        cached = self._cache.observe(request) if hasattr(request, "messages") and hasattr(request, "tool") else 0
        usage = Usage(
            input_tokens=tokens_in,
            cached_input_tokens=min(tokens_in, int(cached)),
            output_tokens=len(arguments) // 4,
            latency_s=time.perf_counter() - t0,
            calls=1,
            estimated=True,
        )
        self._calls += 1
        call = ActCall(call_id=f"call_{self._info.episode_id or 'ep'}_{self._calls}", arguments=arguments)
        self._last_call_id = call.call_id
        return ModelReply(call=call, usage=usage, raw={"privileged": True, "arguments": arguments})


@hookimpl
def roboicl_register(registrar):
    registrar.model("scripted", ScriptedModel)
