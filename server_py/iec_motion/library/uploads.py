"""Where uploads live: their bytes by content and the index of who uploaded what.

Uploads are owned and immutable. Their bytes are stored by content
(`uploads/blobs/<sha256>.bvh`) and their id names the content ("uploads/<name>-<12 hex of
the SHA-256>"), so an id always means the same motion: uploading other bytes under the
same name makes another id, never changes a session made from the first.
`uploads/index.json` records each upload's name, owner (an opaque client identity) and
whether it was removed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .. import cache

__all__ = ["INDEX_NAME", "UPLOAD_PREFIX", "UploadIndex", "upload_id"]

INDEX_NAME = "index.json"
UPLOAD_PREFIX = "uploads/"


def upload_id(slug: str, digest: str) -> str:
    return f"{UPLOAD_PREFIX}{slug}-{digest[:12]}"


class UploadIndex:
    """The uploads folder's index (records by upload id) and its blobs."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder
        self.records: dict[str, dict[str, Any]] = {}

    def blob_path(self, digest: str) -> Path:
        assert self.folder is not None
        return self.folder / "blobs" / f"{digest}.bvh"

    def _path(self) -> Path:
        assert self.folder is not None
        return self.folder / INDEX_NAME

    def read(self) -> None:
        """Load the index from disk (nothing if there is no uploads folder or index)."""
        self.records = {}
        if self.folder is None:
            return
        path = self._path()
        if not path.is_file():
            return
        try:
            found = json.loads(path.read_text(encoding="utf-8")).get("uploads", {})
        except (OSError, ValueError, AttributeError) as exc:
            raise ValueError(
                f"{path} is damaged ({exc}); restore it from a backup or move it away "
                "(the uploads it lists then become unknown)"
            ) from None
        self.records = {str(k): dict(v) for k, v in found.items() if isinstance(v, dict)}

    def write(self) -> None:
        text = json.dumps({"version": 1, "uploads": self.records}, indent=1, sort_keys=True)
        cache.atomic_write(self._path(), text.encode("utf-8"))

    def legacy_files(self) -> list[Path]:
        """Uploads an older server stored as uploads/<name>.bvh (same ids as before)."""
        if self.folder is None or not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.glob("*") if p.suffix.lower() == ".bvh")
