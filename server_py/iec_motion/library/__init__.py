"""The motion library: a folder of BVH files, indexed, preprocessed and cached.

- entries.py: what the library holds (Entry, LoadError, the changes copies replay);
  which engines can use each entry is what the `support` function the library is given
  says (engines.support: each engine says itself; the library imports none);
- loading.py: the folder's files, manifest and settings, and each motion preprocessed
  the way the engines want it (the synthetic T-pose frame 0 of the CMU MotionBuilder
  conversions dropped, skeleton facts read, turned Y-up);
- motion_cache.py: parsed motions cached on disk, so a restart reads no BVH text;
- snapshot.py: a whole folder's entries in one cache directory, read at once;
- uploads.py: uploads' bytes by content and the index of who uploaded what;
- library.py: the Library itself (access, uploads, copies in other processes, groups);
- interface.py: the typed view of a library that engines and preparation read.
"""

from .entries import Change, Entry, LoadError, Support
from .interface import LibraryLike
from .library import GROUP_TASK, LOAD_TASK, Library
from .loading import (
    DEFAULT_DATA_DIR,
    SETTINGS_NAMES,
    default_cache_dir,
    preprocess,
    read_settings,
    slug,
)
from .motion_cache import PREPROCESS_VERSION

__all__ = [
    "DEFAULT_DATA_DIR",
    "GROUP_TASK",
    "LOAD_TASK",
    "PREPROCESS_VERSION",
    "SETTINGS_NAMES",
    "Change",
    "Entry",
    "Library",
    "LibraryLike",
    "LoadError",
    "Support",
    "default_cache_dir",
    "preprocess",
    "read_settings",
    "slug",
]
