"""A model backend for tests: answers with a fixed list of raw argument strings."""

from __future__ import annotations

from roboicl_core.contracts import EpisodeInfo
from roboicl_core.types import ActCall, ModelReply, Usage


class ListModel:
    """Answers request i with ``replies[i]`` (the last one repeats); ``None`` is a reply without a tool call."""

    name = label = "list"

    def __init__(self, replies):
        self.replies = list(replies)
        self.requests = []

    def start_episode(self, info: EpisodeInfo) -> None:
        self.info = info

    def propose(self, request) -> ModelReply:
        self.requests.append(request)
        i = len(self.requests) - 1
        args = self.replies[min(i, len(self.replies) - 1)]
        if args is None:
            return ModelReply(call=None, usage=Usage(calls=1), error="the reply held no act tool call")
        return ModelReply(call=ActCall(f"call_{i}", args), usage=Usage(calls=1, input_tokens=10))
