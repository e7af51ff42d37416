"""What changed between two stored requests, message by message (for the episode viewer).

Each message of a stored request (``requests/NNNN.json``) is reduced to a fingerprint (its canonical
JSON) and a one-line summary: its kind (user text and images, act call, receipt) and the start of its
text, or the images it holds. ``diff`` reports the prefix the two requests share, the messages the
newer one adds and those it drops: what a provider's prompt cache can reuse, what the model reads
for the first time and what memory folded into a gap.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass
from typing import Any

#: Characters of a message's text shown in its summary.
SUMMARY_CHARS = 140


def message_summary(message: dict[str, Any]) -> str:
    kind = message.get("type") or message.get("role") or "message"
    if kind == "tool_call":
        return f"act call {message.get('call_id', '')}: {str(message.get('arguments', ''))[:SUMMARY_CHARS]}"
    if kind == "tool_result":
        return f"receipt {message.get('call_id', '')}: {str(message.get('output', ''))[:SUMMARY_CHARS]}"
    texts, images = [], 0
    for part in message.get("parts", ()):
        if part.get("type") == "image":
            images += 1
        elif part.get("type") == "text":
            texts.append(str(part.get("text", "")))
    text = " ".join(texts).replace("\n", " ")
    pictures = f" [{images} image{'s' if images != 1 else ''}]" if images else ""
    return f"{kind}{pictures}: {text[:SUMMARY_CHARS]}"


def fingerprints(request: dict[str, Any]) -> list[tuple[str, str]]:
    """(fingerprint, summary) of every message of a stored request, in order."""
    out = []
    for m in request.get("messages", []):
        body = json.dumps(m, sort_keys=True, separators=(",", ":"))
        out.append((hashlib.sha256(body.encode()).hexdigest()[:16], message_summary(m)))
    return out


@dataclass
class RequestDiff:
    shared_prefix: int
    """Messages at the start that are byte-identical in both requests."""
    added: list[str]
    """Summaries of messages the newer request holds and the older did not."""
    dropped: list[str]
    """Summaries of messages the older request held and the newer does not (folded into gaps)."""
    instructions_changed: bool = False


def _unmatched(xs: list[tuple[str, str]], ys: list[tuple[str, str]]) -> list[str]:
    """Summaries of the messages of ``xs`` that ``ys`` does not hold (counting repeats), in order."""
    left = Counter(fp for fp, _ in ys)
    out = []
    for fp, summary in xs:
        if left[fp] > 0:
            left[fp] -= 1
        else:
            out.append(summary)
    return out


def diff(older: dict[str, Any], newer: dict[str, Any]) -> RequestDiff:
    a, b = fingerprints(older), fingerprints(newer)
    shared = 0
    while shared < min(len(a), len(b)) and a[shared][0] == b[shared][0]:
        shared += 1
    changed = older.get("instructions") != newer.get("instructions") or older.get("tool") != newer.get("tool")
    return RequestDiff(shared, _unmatched(b, a), _unmatched(a, b), changed)


__all__ = ["RequestDiff", "diff", "fingerprints", "message_summary"]
