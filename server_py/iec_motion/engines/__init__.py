"""The engines, by kind: the one place that lists them.

The service reaches every engine through these functions and the EngineSession
interface (engines/base.py): it never imports an engine module or names a kind. A new
engine is a subclass of EngineSession added to ENGINES below.

Importing this package imports no engine: each is imported when first asked for, so
that a worker process that needs only one (a table build, say) loads only that one.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..errors import InvalidArgument

# The state format and its migration, and the options' declarations: data the service
# reads without naming an engine (both modules import no engine).
from .legacy import STATE_FORMAT, migrate
from .options import proto_field, specs

if TYPE_CHECKING:
    from ..library import Library
    from ..motion import Motion
    from .base import EngineSession
    from .preparation import Preparation

__all__ = [
    "KINDS",
    "STATE_FORMAT",
    "create",
    "engine_class",
    "import_deferred",
    "migrate",
    "options_class",
    "preparation_work",
    "proto_field",
    "rating_kind",
    "restore",
    "specs",
    "support",
]

#: The engines' kinds, in the order the wire and the viewer list them.
KINDS = ("generate", "edit", "retrieve")


def _classes() -> dict[str, type[EngineSession]]:
    from .edit import EditSession
    from .generate.engine import GenerateSession
    from .retrieve import RetrieveSession

    return {cls.kind: cls for cls in (GenerateSession, EditSession, RetrieveSession)}


def engine_class(kind: str) -> type[EngineSession]:
    classes = _classes()
    if kind not in classes:
        raise InvalidArgument(f"unknown engine {kind!r}; use one of {sorted(classes)}")
    return classes[kind]


def create(
    kind: str,
    library: Library,
    options: Mapping[str, Any],
    ga: Mapping[str, Any] | None,
    seed: int,
) -> EngineSession:
    return engine_class(kind)(library, options, ga, seed)


def restore(kind: str, library: Library, state: Mapping[str, Any]) -> EngineSession:
    return engine_class(kind)(
        library, state["engine_options"], None, int(state["seed"]), state=state
    )


def options_class(kind: str) -> type:
    """The declaration of an engine's options (engines/options.py)."""
    return engine_class(kind).options_class


def rating_kind(kind: str) -> str:
    """ "scores" (1..5) or "levels" (bad / normal / good): what the engine's ratings are."""
    return engine_class(kind).rating_kind


def support(motion: Motion) -> dict[str, str]:
    """Per engine kind, "" if it can use the motion, else why not in plain words (what a
    Library lists per entry when it is given this function)."""
    return {kind: engine_class(kind).unusable(motion) for kind in KINDS}


def import_deferred() -> None:
    """Import what the engines import only where first used (scipy.fft, for Edit's
    wavelets: about half a second of CPU, seconds under load): an engine host does it
    before it is offered sessions, so that no CreateSession pays it; a process that only
    names the engines (the server) never does."""
    import scipy.fft  # noqa: F401


def preparation_work(name: str) -> Preparation:
    """The work an engine's sessions wait for, by the name the engine gives it
    (EngineSession.preparation; engines/preparation.py): what the service's preparers
    run, without naming the engine."""
    for kind in KINDS:
        cls = engine_class(kind)
        work = cls.preparation_work() if cls.preparation == name else None
        if work is not None:
            return work
    raise InvalidArgument(f"no engine prepares {name!r}")
