"""The option tables in docs/, written from the declarations (engines/options.py).

    python -m iec_motion.engines.option_docs    # rewrite every table that is stale

Each page holds its table between `<!-- options: MESSAGE -->` and `<!-- end options -->`;
tests/test_options.py checks that every one is what the declaration says.
"""

from __future__ import annotations

import re
from pathlib import Path

from .edit import EditOptions
from .ga import GaOptions
from .generate.options import GenerateOptions
from .options import table
from .retrieve_options import RetrieveOptions

#: (doc page, options class, proto message) of every declaration.
DECLARATIONS: list[tuple[str, type, str]] = [
    ("docs/iec-core.md", GaOptions, "GaOptions"),
    ("docs/generate.md", GenerateOptions, "GenerateOptions"),
    ("docs/edit.md", EditOptions, "EditOptions"),
    ("docs/retrieve.md", RetrieveOptions, "RetrieveOptions"),
]


def documented(text: str, cls: type, message: str) -> str:
    """`text` with the table between its `<!-- options: MESSAGE -->` marker and the next
    `<!-- end options -->` replaced by the current one."""
    start, end = f"<!-- options: {message} -->\n", "<!-- end options -->"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise ValueError(f"no {start.strip()} ... {end} block")
    return pattern.sub(lambda _: start + table(cls, message) + end, text)


def write_docs(root: Path) -> list[Path]:
    """Rewrite every doc's option table from the declarations; the pages changed."""
    changed = []
    for page, cls, message in DECLARATIONS:
        path = root / page
        text = path.read_text(encoding="utf-8")
        new = documented(text, cls, message)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(path)
    return changed


if __name__ == "__main__":
    for p in write_docs(Path(__file__).resolve().parents[3]):
        print(f"rewrote {p}")
