"""Credentials the process knows of, and their redaction from whatever it writes or prints.

A ground-floor module (it imports nothing of RoboICL), so every layer and plugin that handles a key
or writes text can reach it: a backend registers a literal key it was handed, the run-directory
writer, the console and the log records redact the known values. Known are the values of environment
variables that look like credentials (``SECRET_ENV_SUFFIXES``) and the registered ones.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Iterable
from typing import Any

SECRET_ENV_SUFFIXES = ("_API_KEY", "_TOKEN", "_SECRET", "_KEY")
REDACTED = "[redacted]"

#: Credentials this process was handed other than through the environment (a literal
#: ``model.api_key`` on the command line); redacted like environment keys from then on.
_REGISTERED_SECRETS: set[str] = set()


def secret_values() -> list[str]:
    """Values of environment variables that look like credentials, and registered secrets."""
    env = [
        v
        for k, v in os.environ.items()
        if k.upper().endswith(SECRET_ENV_SUFFIXES) and isinstance(v, str) and len(v) >= 8
    ]
    return [*env, *sorted(_REGISTERED_SECRETS - set(env))]


_SECRET_KEYS = {"authorization", "api_key", "x-api-key", "api-key", "x-goog-api-key"}


def config_secrets(data: Any) -> list[str]:
    """String values under credential-looking keys (``api_key``, ...) anywhere in nested config data."""
    found: list[str] = []

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if isinstance(k, str) and k.lower() in _SECRET_KEYS and isinstance(v, str) and v:
                    found.append(v)
                else:
                    walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)

    walk(data)
    return found


def register_secrets(values: Iterable[Any]) -> None:
    """Redact these values from everything written from now on (short ones would mangle text)."""
    _REGISTERED_SECRETS.update(v for v in values if isinstance(v, str) and len(v) >= 8)


_LOG_REDACTION = False


def install_log_redaction() -> None:
    """Redact known secrets from every log record of the process (Hydra's job lines included).

    Hydra logs each job's overrides (``#0 : model.api_key=...``) before any job code runs, through
    handlers it configures itself, so the record factory is the one place that sees them all.
    """
    global _LOG_REDACTION
    if _LOG_REDACTION:
        return
    _LOG_REDACTION = True
    make = logging.getLogRecordFactory()

    def redacted(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = make(*args, **kwargs)
        try:
            message = record.getMessage()
        except Exception:  # a malformed record is logging's problem to report, not ours
            return record
        clean = redact_text(message)
        if clean != message:
            record.msg, record.args = clean, ()
        return record

    logging.setLogRecordFactory(redacted)


def redact_text(text: str, secrets: Iterable[str] | None = None, replacement: str = REDACTED) -> str:
    """``text`` with every known secret value replaced (for files written as text, not JSON)."""
    for s in secret_values() if secrets is None else secrets:
        if s:
            text = text.replace(s, replacement)
    return text


_SECRET_KEY_IN_JSON = re.compile("|".join(f'"{re.escape(k)}":' for k in sorted(_SECRET_KEYS)), re.IGNORECASE)


def may_hold_secrets(text: str, values: Iterable[str]) -> bool:
    """Whether JSON ``text`` shows a credential key or one of ``values`` (in its JSON-escaped form)."""
    return bool(_SECRET_KEY_IN_JSON.search(text)) or any(json.dumps(s)[1:-1] in text for s in values)


def scrub(data: Any, secrets: Iterable[str] | None = None) -> Any:
    """A copy of ``data`` with credential-looking keys and known secret values redacted."""
    values = [s for s in (secret_values() if secrets is None else secrets) if s]

    def walk(x: Any) -> Any:
        if isinstance(x, dict):
            return {
                k: (REDACTED if isinstance(k, str) and k.lower() in _SECRET_KEYS and v not in (None, "")
                    else walk(v))
                for k, v in x.items()
            }
        if isinstance(x, (list, tuple)):
            return [walk(v) for v in x]
        if isinstance(x, str) and values:
            for s in values:
                if s in x:
                    x = x.replace(s, REDACTED)
        return x

    return walk(data)


__all__ = ["REDACTED", "SECRET_ENV_SUFFIXES", "config_secrets", "install_log_redaction", "may_hold_secrets",
           "redact_text", "register_secrets", "scrub", "secret_values"]
