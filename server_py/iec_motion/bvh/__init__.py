"""BVH reading and writing that survives real files.

Reading is in two parts. The HIERARCHY is small: a tokenizer walks it keeping each
token's offset, and the line and column are worked out only when an error needs them.
The MOTION block is most of the file: it is checked and converted in bulk with numpy, and
only when the bulk check finds something wrong does a row-by-row scan look for the first
bad line to name it. See docs/motion-core.md for the reading rules.

One module per concern: tokens (the patterns every reader shares), errors (BvhError
with its file, line and column), header (the one-pass read of the usual layout), rows
(the MOTION rows in bulk), reader (load / loads and the token-by-token reader that says
where a file is wrong), writing (dumps, portable). This package re-exports what the rest
of the code uses.
"""

from __future__ import annotations

from ..motion import Motion
from .errors import BvhError, BvhWarning
from .reader import load, loads
from .writing import dump, dumps, export_text, portable

__all__ = [
    "BvhError",
    "BvhWarning",
    "Motion",
    "dump",
    "dumps",
    "export_text",
    "load",
    "loads",
    "portable",
]
