"""Output: CSV time series, VTK ``.vtu`` frames, ``.pvd`` series, PNG snapshots.

Every file is written to a temporary name in the same directory, flushed to disk and renamed
over the target (``os.replace`` is atomic on POSIX), so a crash leaves either the old file or
the new one, never half of one. The CSV series is rewritten whole each time a row arrives
(the rows are few: one per ``every`` block), which keeps the same guarantee.
"""

from __future__ import annotations

import base64
import contextlib
import csv
import io
import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **kw):
    """Open a temporary sibling of ``path`` for writing; rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8", newline="") as f:
        f.write(text)


def _cell(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))  # round-trips exactly
    return str(v)


class CSVSeries:
    """A CSV time series: header, then one row per ``append``; vector values get one
    column per component (``com_x, com_y, com_z``)."""

    def __init__(self, path, columns: list[str], dim: int = 3):
        self.path = Path(path)
        self.columns = list(columns)
        self.dim = dim
        self.header: list[str] | None = None
        self.rows: list[list[str]] = []

    def _expand(self, values: dict) -> tuple[list[str], list[str]]:
        names, cells = [], []
        for c in self.columns:
            v = values[c]
            if np.ndim(v):
                for k, x in enumerate(np.asarray(v).reshape(-1)):
                    names.append(f"{c}_{'xyz'[k] if k < 3 else k}")
                    cells.append(_cell(x))
            else:
                names.append(c)
                cells.append(_cell(v))
        return names, cells

    def append(self, step: int, time: float, values: dict) -> None:
        names, cells = self._expand(values)
        if self.header is None:
            self.header = ["step", "time", *names]
        self.rows.append([str(int(step)), _cell(time), *cells])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.header)
        w.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())


def read_csv(path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:]])


# ---------------------------------------------------------------------- VTK
_VTK_TYPES = {
    np.dtype(np.float64): "Float64",
    np.dtype(np.float32): "Float32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.uint8): "UInt8",
}
VTK_VERTEX = 1


def _data_array(name: str, a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    if a.dtype not in _VTK_TYPES:
        a = a.astype(np.float64)
    ncomp = a.shape[1] if a.ndim > 1 else 1
    raw = a.tobytes()
    # binary inline data: a UInt64 byte count, then the little-endian values, base64 encoded
    payload = base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")
    return (f'<DataArray type="{_VTK_TYPES[a.dtype]}" Name={quoteattr(name)} '
            f'NumberOfComponents="{ncomp}" format="binary">{payload}</DataArray>')


def vtu_bytes(points: np.ndarray, point_data: dict[str, np.ndarray]) -> bytes:
    pts = np.asarray(points, dtype=np.float64)
    n = pts.shape[0]
    if pts.shape[1] < 3:  # VTK points are always 3-d
        pts = np.hstack([pts, np.zeros((n, 3 - pts.shape[1]))])
    parts = [
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{n}">',
        "<PointData>",
    ]
    for name, a in point_data.items():
        a = np.asarray(a)[:n]
        if a.ndim == 2 and a.shape[1] == 2:
            a = np.hstack([a, np.zeros((n, 1), a.dtype)])  # ParaView shows 3-vectors as arrows
        parts.append(_data_array(name, a))
    parts += [
        "</PointData>",
        "<Points>",
        _data_array("Points", pts),
        "</Points>",
        "<Cells>",
        _data_array("connectivity", np.arange(n, dtype=np.int64)),
        _data_array("offsets", np.arange(1, n + 1, dtype=np.int64)),
        _data_array("types", np.full(n, VTK_VERTEX, dtype=np.uint8)),
        "</Cells>",
        "</Piece>",
        "</UnstructuredGrid>",
        "</VTKFile>",
    ]
    return ("\n".join(parts) + "\n").encode("utf-8")  # property names may be Greek (ω)


def write_vtu(path, points: np.ndarray, point_data: dict[str, np.ndarray]) -> None:
    """One particle frame: points as VTK_VERTEX cells, properties as point data."""
    atomic_write_bytes(path, vtu_bytes(points, point_data))


class PVDSeries:
    """A ParaView ``.pvd`` collection indexing the frames of one series."""

    def __init__(self, path):
        self.path = Path(path)
        self.entries: list[tuple[float, str, int]] = []

    def add(self, time: float, file: str, part: int = 0) -> None:
        self.entries.append((float(time), str(file), int(part)))
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
                 "<Collection>"]
        for t, f, p in self.entries:
            lines.append(f'<DataSet timestep="{t!r}" group="" part="{p}" file={quoteattr(f)}/>')
        lines += ["</Collection>", "</VTKFile>"]
        atomic_write_text(self.path, "\n".join(lines) + "\n")


class FrameWriter:
    """``print SET (props) to "name"``: frames ``DIR/name_000042.vtu`` plus ``DIR/name.pvd``."""

    def __init__(self, out_dir, name: str):
        self.out_dir = Path(out_dir)
        self.name = name
        self.pvd = PVDSeries(self.out_dir / f"{name}.pvd")
        self.frames = 0

    def write(self, ps, names, step: int, time: float) -> Path:
        n = ps.n_local
        data = {"id": ps.arrays["id"][:n]}
        for name in names:
            data[name] = ps.arrays[name][:n]
        fname = f"{self.name}_{step:06d}.vtu"
        path = self.out_dir / fname
        write_vtu(path, ps.arrays["pos"][:n], data)
        self.pvd.add(time, fname)
        self.frames += 1
        return path


# ---------------------------------------------------------------------- PNG
def write_png(path, ps, prop: str | None, domain=None, title: str = "") -> None:
    """A snapshot: an image for a 2-d grid set, else a scatter (x-y in 2-d, x-z in 3-d)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    n = ps.n_local
    fig, ax = plt.subplots(figsize=(6, 5), dpi=100)
    values = None
    if prop is not None:
        values = np.asarray(ps.arrays[prop][:n], dtype=float)
        if values.ndim > 1:
            values = np.linalg.norm(values, axis=1)
    if ps.grid_shape is not None and len(ps.grid_shape) == 2 and values is not None:
        im = ax.imshow(values.reshape(ps.grid_shape).T, origin="lower", cmap="viridis",
                       extent=None if domain is None else
                       (domain.lo[0], domain.hi[0], domain.lo[1], domain.hi[1]))
        fig.colorbar(im, ax=ax, label=prop)
    else:
        pos = ps.arrays["pos"][:n]
        yaxis = 1 if ps.dim == 2 else 2
        sc = ax.scatter(pos[:, 0], pos[:, yaxis], c=values, s=2,
                        cmap="coolwarm" if values is not None else None)
        if values is not None:
            fig.colorbar(sc, ax=ax, label=prop)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("xyz"[yaxis])
    ax.set_title(title or ps.name)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
