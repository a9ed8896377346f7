"""The MOTION rows in bulk (pandas or numpy's loadtxt); None when anything looks off, and
the reader's row scan then says where."""

from __future__ import annotations

import io
import warnings

import numpy as np

#: pandas builds one block per column before it hands back one array, a cost that grows
#: with the columns and not the rows: below this many rows per column loadtxt, whose
#: cost is per value, is the faster reader (benchmarks/bvh.py, small files).
PANDAS_MIN_ROWS_PER_COLUMN = 20.0


def bulk(body: str, num_channels: int, frames: int = 0) -> np.ndarray | None:
    """All rows at once, or None when anything looks off (the row scan then explains).

    pandas' C tokenizer reads the numbers of a long file about twice as fast as numpy's
    loadtxt, with the same values (tested on every shared file); a short wide file (a
    few hundred frames with 6 channels on every joint) goes to loadtxt first, for which
    pandas' fixed per-column cost was 2-10x the whole parse. Whatever one reader does
    not take cleanly goes to the other; loadtxt checks that every non-blank row has the
    same number of values and accepts exactly the numbers NUMBER does, plus nan/inf,
    which the finite check below catches.
    """
    try:
        raw = body.encode("ascii")
    except UnicodeEncodeError:
        return None
    if not raw.strip():
        return np.zeros((0, num_channels))
    if len(raw.lstrip().split(b"\n", 1)[0].split()) != num_channels:
        # A first row of the wrong width: the row scan says where. (pandas would build
        # a column per value first: minutes for a row of 60,000 values.)
        return None
    readers = (read_pandas, read_loadtxt)
    if frames < PANDAS_MIN_ROWS_PER_COLUMN * num_channels:
        readers = (read_loadtxt, read_pandas)
    for read in readers:
        values = read(raw)
        if values is not None and values.ndim == 2 and values.shape[1] == num_channels:
            if np.isfinite(values).all():
                return values
    return None


def read_pandas(raw: bytes) -> np.ndarray | None:
    try:
        import pandas as pd
    except ImportError:  # optional: loadtxt does the same, slower
        return None
    try:
        frame = pd.read_csv(
            io.BytesIO(raw),
            sep=r"\s+",
            header=None,
            dtype=np.float64,
            engine="c",
            na_filter=False,  # "nan", "NA", "" are errors here, not missing values
            comment=None,
            skip_blank_lines=True,
        )
    except Exception:  # noqa: BLE001 - anything odd is loadtxt's (and the row scan's) to judge
        return None
    return np.ascontiguousarray(frame.to_numpy(dtype=np.float64))


def read_loadtxt(raw: bytes) -> np.ndarray | None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.loadtxt(
                io.BytesIO(raw), dtype=np.float64, comments=None, ndmin=2, encoding=None
            )
    except (ValueError, OverflowError):
        return None


def convert_rows(body: str, rows: int, num_channels: int) -> np.ndarray:
    tokens = body.split()[: rows * num_channels]
    return np.array(tokens, dtype=np.float64).reshape(rows, num_channels)
