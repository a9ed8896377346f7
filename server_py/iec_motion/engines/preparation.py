"""What an engine's sessions need built before they start, as the service sees it.

An engine names its preparation (`EngineSession.preparation`) and gives the work behind
that name (`EngineSession.preparation_work`) in one of two shapes:

- PerOptions: one artefact for each set of options a session asks for (Generate's
  transition table of the clips it names);
- PerLibrary: one artefact for the library as it is stored (Retrieve's feature index).

The service (service/preparation.py, service/readiness.py) finds the work through the
registry (`engines.preparation_work`), runs `build` in a background worker process and answers
UNAVAILABLE with the progress until it is done; it never imports the engine. This module
imports no engine.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..library import Library
    from ..progress import Progress

__all__ = ["PerLibrary", "PerOptions", "Preparation"]


class PerOptions(ABC):
    """Work that depends on a session's options. Every method but `build` is quick (hashes
    and file checks): the server calls them on a thread while requests wait."""

    #: The progress task (GetLibraryStatus) every build reports under.
    task: str
    #: A build costing at most this (`cost`) is awaited by the request that needs it.
    small_cost: int

    @abstractmethod
    def resolve(self, library: Library, options: Mapping[str, Any]) -> dict[str, Any]:
        """The options a build is for: the request's, its defaults filled in."""

    @abstractmethod
    def key(self, library: Library, o: Mapping[str, Any]) -> str:
        """What the artefact of resolved options `o` is stored under."""

    @abstractmethod
    def built(self, library: Library, o: Mapping[str, Any]) -> bool:
        """The artefact of `o` is on disk."""

    @abstractmethod
    def cost(self, library: Library, o: Mapping[str, Any]) -> int:
        """About how much work a build is, in the units of `small_cost`."""

    @abstractmethod
    def family(self, o: Mapping[str, Any]) -> str:
        """The options but the clips: artefacts of one family can stand in for each other
        while the one asked for is built."""

    @abstractmethod
    def default_options(self, library: Library, clips: Any) -> dict[str, Any]:
        """The resolved options of the default sessions on `clips` (a library-like view
        of the server's own clips)."""

    @abstractmethod
    def build(self, library: Library, o: Mapping[str, Any], progress: Progress) -> str:
        """In a worker process: build and store the artefact of `o`; its key."""


class PerLibrary(ABC):
    """Work done once for the library's content (again after it changes)."""

    #: The progress task (GetLibraryStatus) the build reports under.
    task: str

    @abstractmethod
    def built(self, library: Library) -> bool:
        """The artefact of the library as it is now is on disk (a file check)."""

    @abstractmethod
    def build(self, library: Library, progress: Progress) -> str:
        """In a worker process: build and store it; the content key it was built for."""


Preparation = PerOptions | PerLibrary
