"""The server's identity: a random id kept in its data dir.

Sessions live in the data dir, so the data dir is what a client's saved sessions belong
to: every run on the same data dir answers with the same id, whatever its address or
port (``iec-motion run`` picks a free port each time). Clients read it from
``LibraryStatus.server_id`` and key their saved sessions by it, not by the URL.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

FILE = "server-id"


def server_id(data_dir: Path) -> str:
    """The id stored in ``data_dir``, made (at random) on the first run. The file is
    created exclusively, so two servers started at once on one data dir agree."""
    path = data_dir / FILE
    try:
        existing = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        existing = ""
    if existing:
        return existing
    new = secrets.token_hex(16)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        # Another server made it between our read and our create: take its id.
        return path.read_text(encoding="ascii").strip() or new
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(new + "\n")
    return new
