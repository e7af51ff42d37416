#!/usr/bin/env python3
"""Zero-shot on a real provider: a frozen VLM drives the Franka Panda on Lift with no demonstrations.

    python examples/zero_shot_real_provider.py                                 # openai/gpt-4.1-mini
    python examples/zero_shot_real_provider.py anthropic/claude-sonnet-4-5 layouts=3
    python examples/zero_shot_real_provider.py gemini/gemini-2.5-flash task=stack
    python examples/zero_shot_real_provider.py hosted_vllm/Qwen2.5-VL-72B model.api_base=http://localhost:8000/v1

The first argument is a litellm model string (default ``openai/gpt-4.1-mini``); every further
argument is a Hydra override added to::

    python -m roboicl_core embodiment=franka task=lift shots=0 layouts=1 model=litellm model.name=MODEL

K=0 gives the model B=25 LIVE memory slots and no TRAIN context. Lift has a 200-step limit and
H=5, so an episode makes at most 40 model calls, each with up to 50 images of 640x480 (the request
grows as memory fills, and the stable prefix is cache-marked). ``python -m roboicl_core
embodiment=franka task=lift shots=0 layouts=1`` runs the same episode offline with the scripted
model and prints its (estimated) token counts, a cheap way to size a budget first.

Keys come from the provider's usual variable. When it is not set the script says which one to
export and exits 0 without starting anything, so it is safe to run anywhere (CI included).
"""

from __future__ import annotations

import os
import subprocess
import sys

DEFAULT_MODEL = "openai/gpt-4.1-mini"

#: The key variable of the common hosted providers. Other providers are checked by the litellm
#: plugin itself, which refuses a missing key before the first episode with the variable's name.
KEY_VARIABLES = {
    "openai": ("OPENAI_API_KEY",),
    "anthropic": ("ANTHROPIC_API_KEY",),
    "gemini": ("GEMINI_API_KEY",),
    "openrouter": ("OPENROUTER_API_KEY",),
}


def missing_key(model: str, overrides: list[str]) -> str | None:
    """The variable to export for ``model``, or ``None`` when a key is there (or none is needed)."""
    if any(o.split("=", 1)[0] in ("model.api_key", "model.api_key_env") for o in overrides):
        return None  # the user named the key another way; the plugin checks it
    provider = model.split("/", 1)[0] if "/" in model else ""
    names = KEY_VARIABLES.get(provider)
    if not names or any(os.environ.get(n) for n in names):
        return None
    return names[0]


def command(model: str, overrides: list[str]) -> list[str]:
    return [sys.executable, "-m", "roboicl_core", "embodiment=franka", "task=lift", "shots=0", "layouts=1",
            "model=litellm", f"model.name={model}", *overrides]


def main(argv: list[str]) -> int:
    model = argv[0] if argv and "=" not in argv[0] else DEFAULT_MODEL
    overrides = argv[1:] if argv and "=" not in argv[0] else argv
    key = missing_key(model, overrides)
    if key is not None:
        print(f"zero_shot_real_provider: {model} needs ${key}, which is not set; nothing was run.\n"
              f"Export it (export {key}=...) and run this script again, or pass a model string whose "
              f"key you have (anthropic/..., gemini/..., hosted_vllm/... with model.api_base=...).")
        return 0
    cmd = command(model, overrides)
    print("running:", " ".join(cmd[1:]), flush=True)
    return subprocess.call(cmd)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
