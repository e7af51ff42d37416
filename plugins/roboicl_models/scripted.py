"""``model=scripted``: the task's privileged scripted expert answering through the act tool.

It is the offline default so that ``python -m roboicl_core`` runs on a fresh machine without keys.
Its replies go through the same parsing, validation, execution and receipts as a real model's; its
results are labelled privileged because the expert reads simulator state a VLM never sees.
Optional noise, drift and latency emulate an imperfect, slow policy for memory and gate studies.
"""

from __future__ import annotations

import json
import time

import numpy as np

from roboicl_core import hookimpl
from roboicl_core.contracts import EpisodeInfo
from roboicl_core.types import ActCall, ModelReply, Usage


class ScriptedModel:
    name = "scripted"
    privileged = True

    def __init__(self, noise_m: float = 0.0, drift_m: float = 0.0, latency_s: float = 0.0,
                 seed: int = 0, **_: object) -> None:
        if noise_m < 0 or drift_m < 0 or latency_s < 0:
            raise ValueError("model.noise_m, model.drift_m and model.latency_s must be >= 0")
        self.noise_m = float(noise_m)
        self.drift_m = float(drift_m)
        self.latency_s = float(latency_s)
        self.seed = int(seed)
        self._info: EpisodeInfo | None = None
        self._expert = None
        self._rng = np.random.default_rng(seed)
        self._drift_dir: np.ndarray | None = None
        self._calls = 0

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

    def _perturb(self, rows: np.ndarray) -> np.ndarray:
        spec = self._info.spec
        rows = np.array(rows, dtype=float)
        if not (self.noise_m or self.drift_m):
            return rows
        for i in range(len(spec.arms)):
            sl = spec.arm_slice(i)
            t = rows[:, sl][:, :3]
            t = t + self._rng.normal(scale=self.noise_m, size=t.shape) + self.drift_m * self._drift_dir
            # An imperfect policy still answers inside the published bounds.
            norms = np.linalg.norm(t, axis=1, keepdims=True)
            scale = np.minimum(1.0, (spec.max_translation_m * 0.999) / np.maximum(norms, 1e-12))
            rows[:, sl.start : sl.start + 3] = t * scale
        return rows

    def propose(self, request) -> ModelReply:
        if self._info is None:
            raise RuntimeError("start_episode() must be called before propose()")
        t0 = time.perf_counter()
        if self.latency_s:
            time.sleep(self.latency_s)
        rows = self._perturb(self._expert.plan(self._info.horizon))
        note = str(getattr(self._expert, "note", "") or "scripted expert plan")[:400]
        arguments = json.dumps(
            {"actions": np.round(rows, 6).tolist(), "execution_note": note}, separators=(",", ":")
        )
        tokens_in = int(request.estimated_tokens)
        # Estimate of what a caching provider would hit: nothing on the first call of an
        # episode, then the marked stable prefix the previous request already sent.
        share = request.cacheable_share if self._calls else 0.0
        usage = Usage(
            input_tokens=tokens_in,
            cached_input_tokens=int(tokens_in * share),
            output_tokens=len(arguments) // 4,
            latency_s=time.perf_counter() - t0,
            calls=1,
            estimated=True,
        )
        self._calls += 1
        call = ActCall(call_id=f"call_{self._info.episode_id or 'ep'}_{self._calls}", arguments=arguments)
        return ModelReply(call=call, usage=usage, raw={"privileged": True, "arguments": arguments})


@hookimpl
def roboicl_register_models(register):
    register("scripted", ScriptedModel)
