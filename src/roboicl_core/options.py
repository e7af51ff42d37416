"""A plugin's options are its factory's keyword parameters: one checker reads them from the signature.

``embodiment.render=false``, ``memory.tail=4`` or ``model.noise_m=0.01`` reach the factory a plugin
registered as keyword arguments, and that signature is the only declaration of them: ``conform``
reads it and refuses an option the factory does not take (naming those it does, with their
defaults) or a value its annotation refuses (``embodiment.ramp=maybe`` for a ``bool``), naming where
the options are declared. The registry hands out every factory wrapped in ``Checked``, so each kind
(embodiment, model, memory, gate, demonstration source) is checked the same way, before any
episode starts and again whenever one is built. A factory that accepts ``**kwargs`` declares
nothing and is not checked, so none of ours does.

Factories that import heavy libraries (a simulator, a provider SDK) on first use are made with
``lazy("package.module:Class")``: calling it imports the module and builds the object, and its
signature is the target's, read on demand, so registering stays cheap and checking still works.
"""

from __future__ import annotations

import collections.abc
import contextlib
import difflib
import importlib
import inspect
import sys
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

_KEYWORDS = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)


def accepted(factory: Callable[..., Any]) -> dict[str, inspect.Parameter] | None:
    """The keyword options ``factory`` takes, or ``None`` when it takes any (``**kwargs``)."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: nothing to check against
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return None
    return {p.name: p for p in parameters if p.kind in _KEYWORDS and not p.name.startswith("_")}


def closest(name: str, known: Iterable[str]) -> str | None:
    """The known name ``name`` is most likely a misspelling of, if one is close enough."""
    found = difflib.get_close_matches(name, sorted(set(known)), n=1, cutoff=0.7)
    return found[0] if found else None


def did_you_mean(name: str, known: Iterable[str], prefix: str = "") -> str:
    """`` (did you mean PREFIXclose?)`` for a misspelt ``name``, or nothing."""
    close = closest(name, known)
    return f" (did you mean {prefix}{close}?)" if close else ""


class UnknownTaskError(LookupError):
    """A task name the selected embodiment has not registered; the message lists those it has."""


def task_named(registry: Any, embodiment: str, name: str, single: bool = True) -> Any:
    """``registry.task(embodiment, name)``; an unknown name is refused listing the embodiment's registered
    tasks, the closest first (``single``: given as ``task=NAME``, else as one of ``tasks=[...]``)."""
    try:
        return registry.task(embodiment, name)
    except LookupError:
        known = sorted(t.name for t in registry.tasks_for(embodiment))
        owners = sorted({r.obj.embodiment for r in registry.entries["task"].values() if r.obj.name == name})
        if owners:
            raise UnknownTaskError(
                f"task {name!r} belongs to embodiment {owners[0]!r}, not {embodiment!r}; pass "
                f"embodiment={owners[0]} or one of {embodiment!r}'s tasks: {', '.join(known) or '(none)'}."
            ) from None
        hint = did_you_mean(name, known, "task=" if single else "")
        raise UnknownTaskError(
            f"unknown task {name!r} for embodiment {embodiment!r}{hint}; known tasks: {', '.join(known) or '(none)'}."
        ) from None


class OptionError(ValueError):
    """An option the plugin's factory does not take, or a value its annotation refuses."""


def unknown_options(factory: Callable[..., Any], options: Mapping[str, Any]) -> tuple[list[str], str]:
    """The options ``factory`` does not take, and the known ones listed as ``name=default, ...``."""
    known = accepted(factory)
    if known is None:
        return [], ""
    listed = ", ".join(n if p.default is inspect.Parameter.empty else f"{n}={p.default!r}"
                       for n, p in known.items()) or "none"
    return sorted(set(options) - set(known)), listed


def _suggested(unknown: list[str], factory: Callable[..., Any], kind: str = "") -> str:
    """`` Did you mean model.noise_m?`` for the first unknown option close to a known one."""
    close = closest(unknown[0], accepted(factory) or {})
    return f" Did you mean {kind + '.' if kind else ''}{close}?" if close else ""


def _target(factory: Callable[..., Any]) -> Any:
    """What ``factory`` builds: a lazy factory's target, a checked factory's factory, else itself."""
    while True:
        if isinstance(factory, lazy):
            factory = factory.resolve()
        elif isinstance(factory, Checked):
            factory = factory.factory
        else:
            return factory


def declared_in(factory: Callable[..., Any]) -> str:
    """Where ``factory``'s options are declared: ``Name in path/to/module.py``, relative to the cwd when under it."""
    target = _target(factory)
    label = getattr(target, "__qualname__", None) or type(target).__name__
    try:
        source = inspect.getsourcefile(target)
    except TypeError:  # a builtin
        source = None
    if not source:
        return label
    path = Path(source)
    with contextlib.suppress(ValueError):
        path = path.resolve().relative_to(Path.cwd().resolve())
    return f"{label} in {path}"


def _hints(factory: Callable[..., Any]) -> dict[str, Any]:
    """The annotations of ``factory``'s parameters, evaluated (``{}`` when they cannot be)."""
    target = _target(factory)
    function = target.__init__ if inspect.isclass(target) else target
    try:
        return typing.get_type_hints(function)
    except Exception:  # noqa: BLE001 - an annotation naming what is not importable: nothing to check by type
        return {}


_NOT = object()
"""``_conformed``'s answer for a value its type refuses."""


def _conformed(value: Any, tp: Any) -> Any:
    """``value`` as type ``tp`` takes it (an int where a float is declared becomes a float), else ``_NOT``."""
    if tp is Any or tp is object or tp is inspect.Parameter.empty:
        return value
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union or origin is types.UnionType:
        if value is None:
            return None if type(None) in args else _NOT
        exact = [a for a in args if a is not type(None) and _is_exact(value, a)]
        for arg in exact + [a for a in args if a is not type(None) and a not in exact]:
            out = _conformed(value, arg)
            if out is not _NOT:
                return out
        return _NOT
    if origin is typing.Literal:
        return value if any(value == a and type(value) is type(a) for a in args) else _NOT
    if tp is bool:
        return value if isinstance(value, bool) else _NOT
    if tp is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else _NOT
    if tp is float:
        return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else _NOT
    if tp is str:
        # Hydra reads `model.name=123` as a number; a declared string takes its text.
        if isinstance(value, str):
            return value
        return str(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else _NOT
    if origin in (list, tuple, collections.abc.Sequence):
        if not isinstance(value, (list, tuple)):
            return _NOT
        item = args[0] if args and (origin is not tuple or len(args) == 2 and args[1] is Ellipsis) else Any
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(args) != len(value):
                return _NOT
            items = [_conformed(v, a) for v, a in zip(value, args, strict=True)]
        else:
            items = [_conformed(v, item) for v in value]
        if any(i is _NOT for i in items):
            return _NOT
        return tuple(items) if origin is tuple else items
    if origin in (dict, collections.abc.Mapping):
        if not isinstance(value, Mapping):
            return _NOT
        key_tp, value_tp = args if len(args) == 2 else (Any, Any)
        pairs = [(_conformed(k, key_tp), _conformed(v, value_tp)) for k, v in value.items()]
        return _NOT if any(k is _NOT or v is _NOT for k, v in pairs) else dict(pairs)
    # Any other class (a plugin's record type, a Path) may take a plain value its factory converts.
    return value


def _is_exact(value: Any, tp: Any) -> bool:
    """``value`` already is a ``tp`` (so a Union tries it before converting to another member)."""
    if tp is float:
        return isinstance(value, float)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    base = typing.get_origin(tp) or tp
    return inspect.isclass(base) and isinstance(value, base)


def _type_text(tp: Any) -> str:
    text = inspect.formatannotation(tp)
    return text.replace("typing.", "").replace("NoneType", "None")


def conform(kind: str, name: str, factory: Callable[..., Any], options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` checked against ``factory``'s signature: each a parameter it takes, of its declared type.

    The one check every plugin kind gets (``kind=name``, e.g. ``embodiment=franka``): an option the
    factory does not take is refused naming those it does; a value its annotation refuses
    (``embodiment.ramp=maybe`` for a ``bool``) is refused naming the declared type and where it is
    declared; an int where a float is declared becomes a float. Returns the values as converted.
    """
    unknown, listed = unknown_options(factory, options)
    if unknown:
        raise OptionError(
            f"{kind}={name} takes no option {', '.join(unknown)}. Known options: {listed}. Remove "
            f"{', '.join(f'{kind}.{u}' for u in unknown)} from the command line or the config that sets it "
            f"(the options are the parameters of {declared_in(factory)}; `python -m roboicl_core --cfg job` "
            f"shows the composed config).{_suggested(unknown, factory, kind)}"
        )
    hints = _hints(factory)
    out = dict(options)
    for key, value in options.items():
        if key not in hints:
            continue
        converted = _conformed(value, hints[key])
        if converted is _NOT:
            raise OptionError(
                f"{kind}.{key}={value!r} is not valid: {kind}={name} declares {key}: {_type_text(hints[key])} "
                f"({declared_in(factory)}); give {kind}.{key} a value of that type."
            )
        out[key] = converted
    return out


def check_options(kind: str, name: str, factory: Callable[..., Any], options: Mapping[str, Any]) -> None:
    """Refuse options ``factory`` does not take or whose values its annotations refuse (see ``conform``)."""
    conform(kind, name, factory, options)


class Checked:
    """A registered factory as the core calls it: every call's options go through ``conform`` first.

    A plain ``ValueError``/``TypeError`` the factory raises (a value it refuses) becomes an
    ``OptionError`` naming the plugin and where it is declared; a plugin's own error classes pass as
    they are, since they already say what to fix.
    """

    def __init__(self, kind: str, name: str, factory: Callable[..., Any]) -> None:
        self.kind, self.name, self.factory = kind, name, factory
        self.__module__ = getattr(factory, "__module__", __name__)  # the plugin's, as the factory's

    def __call__(self, **options: Any) -> Any:
        values = conform(self.kind, self.name, self.factory, options)
        try:
            return self.factory(**values)
        except (ValueError, TypeError) as exc:
            if type(exc) not in (ValueError, TypeError):
                raise
            raise OptionError(f"{self.kind}={self.name}: {exc} (raised by {declared_in(self.factory)})") from exc

    @property
    def __signature__(self) -> inspect.Signature:
        return inspect.signature(_target(self.factory))

    @property
    def __doc__(self) -> str | None:  # type: ignore[override]
        return inspect.getdoc(_target(self.factory))

    def __repr__(self) -> str:
        return f"Checked({self.kind}={self.name}: {self.factory!r})"


class lazy:  # noqa: N801 - used like a function: register("franka", lazy("roboicl_franka.embodiment:FrankaEmbodiment"))
    """A factory for ``"module:attr"`` that imports the module on first call; its signature is the target's."""

    def __init__(self, target: str) -> None:
        module, _, attr = target.partition(":")
        if not module or not attr:
            raise ValueError(f"lazy({target!r}) needs 'package.module:Name'")
        self.target = target
        self._resolved: Callable[..., Any] | None = None
        # The factory belongs to the plugin module that declared it (as a def there would).
        self.__module__ = sys._getframe(1).f_globals.get("__name__", __name__)

    def resolve(self) -> Callable[..., Any]:
        if self._resolved is None:
            module, _, attr = self.target.partition(":")
            self._resolved = getattr(importlib.import_module(module), attr)
        return self._resolved

    def __call__(self, **options: Any) -> Any:
        return self.resolve()(**options)

    @property
    def __signature__(self) -> inspect.Signature:
        return inspect.signature(self.resolve())

    def __repr__(self) -> str:
        return f"lazy({self.target!r})"


__all__ = ["Checked", "OptionError", "accepted", "check_options", "closest", "conform", "declared_in", "did_you_mean",
           "lazy", "task_named", "UnknownTaskError", "unknown_options"]
