"""The one PLY writer of the project: a binary little-endian `vertex` element with header comments.

Convention: a vertex table is a NumPy structured array whose field order is the file's property order
(float32 `<f4`, uchar `u1`, ...). Metadata goes into header comment lines `comment openhype <key>=<value>`
(keys without spaces or '=', values on one line); viewers ignore them. Non-finite floats are refused.
The writer writes where it is told (a path or a binary stream); callers that need an atomic file
write to a temporary path and rename it (`openhype.core.atomic`).
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np
from plyfile import PlyData, PlyElement

COMMENT_PREFIX = "openhype "
# The per-point feature properties of this project: f_hyp_0..f_hyp_{D-1}, float32, after the rest.
FEATURE_PREFIX = "f_hyp_"


def check_output_path(out: str | Path) -> Path:
    """`out` as a Path, or ValueError when it cannot be a PLY file to write (no .ply suffix, a folder,
    a parent that is a file). Checks only the name and the file system, instantly."""
    out = Path(out)
    if out.suffix.lower() != ".ply":
        raise ValueError(f"{out}: the output must be a .ply file")
    if out.is_dir():
        raise ValueError(f"{out}: is a directory")
    if out.parent.exists() and not out.parent.is_dir():
        raise ValueError(f"{out.parent}: is a file, not a folder")
    return out


def vertex_table(columns: dict[str, np.ndarray], dtypes: dict[str, str] | None = None) -> np.ndarray:
    """A structured array from named (N,) columns, in the order given; float32 unless `dtypes` says
    otherwise (e.g. {"red": "u1"})."""
    dtypes = dtypes or {}
    lengths = {len(values) for values in columns.values()}
    if len(lengths) > 1:
        raise ValueError(f"PLY columns differ in length: {sorted(lengths)}")
    table = np.empty(lengths.pop() if lengths else 0, dtype=[(name, dtypes.get(name, "<f4")) for name in columns])
    for name, values in columns.items():
        table[name] = values
    return table


def comment_lines(comments: dict[str, object]) -> list[str]:
    """`openhype key=value` header lines; a key with spaces or '=' or a value with a newline is refused."""
    lines = []
    for key, value in comments.items():
        text = str(value)
        if not key or any(ch in key for ch in "= \n\r") or any(ch in text for ch in "\n\r"):
            raise ValueError(f"PLY comment {key!r}={text!r}: keys need no spaces/'='; no newlines anywhere")
        lines.append(f"{COMMENT_PREFIX}{key}={text}")
    return lines


def write_ply(target: str | Path | BinaryIO, table: np.ndarray, comments: dict[str, object] | None = None) -> None:
    """Write `table` as the `vertex` element of a binary little-endian PLY."""
    for name in table.dtype.names or ():
        if table.dtype[name].kind == "f" and not np.isfinite(table[name]).all():
            raise ValueError(f"refusing to write a PLY with NaN or infinite values (property {name})")
    data = PlyData([PlyElement.describe(table, "vertex")], text=False, byte_order="<",
                   comments=comment_lines(comments or {}))
    if isinstance(target, (str, Path)):
        data.write(str(target))
    else:
        data.write(target)
