"""Strict CSV reading with one-line, file-and-line-named errors, and atomic output folders."""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from graycal.errors import DatasetError, InputError


def _norm_header(cells: list[str]) -> list[str]:
    cells = [c.strip() for c in cells]
    if cells and cells[0].startswith("#"):
        cells[0] = cells[0][1:].strip()
    return cells


def read_csv_columns(path: Path, header: tuple[str, ...], kinds: str) -> list[np.ndarray | list[str]]:
    """Read a CSV whose first line is exactly ``header`` (a leading ``#`` and spaces around
    commas are allowed). ``kinds`` has one letter per column: ``i`` int64, ``f`` finite float,
    ``s`` string. Returns one array (or list of str) per column; raises DatasetError naming the
    file and line for a missing file, wrong header, wrong field count, non-numeric or NaN value.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DatasetError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"cannot read ({getattr(e, 'strerror', None) or e})") from None
    lines = text.splitlines()
    if not lines:
        raise DatasetError(path, f"empty file (expected header {','.join(header)})")
    got = _norm_header(lines[0].split(","))
    if got != list(header):
        raise DatasetError(path, f"unexpected header {lines[0].strip()!r}, expected {','.join(header)!r}")
    n = len(header)
    cols: list[list] = [[] for _ in range(n)]
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != n:
            raise DatasetError(path, f"line {lineno}: expected {n} fields, got {len(cells)}")
        for j, (cell, kind) in enumerate(zip(cells, kinds)):
            cell = cell.strip()
            if kind == "s":
                cols[j].append(cell)
                continue
            try:
                value = int(cell) if kind == "i" else float(cell)
            except ValueError:
                raise DatasetError(path, f"line {lineno}: {header[j]} is not a number: {cell!r}") from None
            if kind == "f" and not math.isfinite(value):
                raise DatasetError(path, f"line {lineno}: {header[j]} is {cell} (not finite)")
            if kind == "i" and not -(2**63) <= value < 2**63:
                raise DatasetError(
                    path, f"line {lineno}: {header[j]} {cell} does not fit a 64-bit integer (nanoseconds?)"
                )
            cols[j].append(value)
    out: list = []
    for col, kind in zip(cols, kinds):
        if kind == "s":
            out.append(col)
        else:
            out.append(np.array(col, dtype=np.int64 if kind == "i" else float))
    return out


def check_strictly_increasing(path: Path, t_ns: np.ndarray, what: str = "timestamps") -> None:
    """Unsorted or duplicate stamps are an error that names the first offending row."""
    d = np.diff(np.asarray(t_ns))
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0])
        kind = "duplicate" if d[i] == 0 else "unsorted"
        raise DatasetError(path, f"{kind} {what}: row {i + 2} ({t_ns[i]}) then row {i + 3} ({t_ns[i + 1]})")


IMU_LIMIT = 1e4  # rad/s and m/s^2: beyond any IMU's range (MEMS: 35-70 rad/s, 160-320 m/s^2)


def check_imu_values(source, t_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
    """A gyro or accelerometer value beyond :data:`IMU_LIMIT` (a corrupted or mis-scaled log) is an
    error naming ``source``, the first such sample's stamp, and its value."""
    for name, unit, v in (("gyro", "rad/s", gyro), ("accelerometer", "m/s^2", accel)):
        bad = np.flatnonzero(np.any(np.abs(v) > IMU_LIMIT, axis=1))
        if bad.size:
            i = int(bad[0])
            raise DatasetError(
                source,
                f"{bad.size} {name} sample(s) beyond +-{IMU_LIMIT:g} {unit}, first at {int(t_ns[i])}: "
                f"{np.round(v[i], 6).tolist()} (corrupted or mis-scaled values)",
            )


def format_float(x: float) -> str:
    """Shortest text that reads back to the same float64."""
    return repr(float(x))


def write_csv(path: Path, header: str, rows: Iterator[list]) -> None:
    with open(path, "w", newline="\n") as f:
        f.write(header + "\n")
        for row in rows:
            f.write(
                ",".join(c if isinstance(c, str) else format_float(c) if isinstance(c, float) else str(c) for c in row)
            )
            f.write("\n")


def check_output_location(out_dir: str | Path, option: str = "--out") -> None:
    """Refuse an output folder that cannot be written, before any work: a name too long for the
    file system, a path below a file, or an existing (or first existing ancestor) folder that is
    not writable, or one the system will not let us create a folder in (a read-only or virtual
    file system, where permission bits say yes): that is tried, and undone. Leaves nothing."""
    out = Path(out_dir).absolute()
    for part in out.parts:
        if len(os.fsencode(part)) > 255:
            raise InputError(option, f"{str(out_dir)[:60]}...: a path component is longer than 255 bytes")
    if out.exists() and not out.is_dir():
        raise InputError(option, f"{out_dir}: exists and is not a folder")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(option, f"{out_dir}: cannot be created below the file {probe}")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(option, f"{out_dir}: no permission to write in {probe}")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".graycal-probe-", dir=probe))
    except OSError as e:
        raise InputError(option, f"{out_dir}: cannot create a folder in {probe} ({e.strerror})") from None


@contextmanager
def atomic_output_dir(out_dir: str | Path, overwrite: bool = False):
    """Yield a temporary folder beside ``out_dir``; on success it replaces ``out_dir``.

    Nothing is left behind on failure, and an existing non-empty ``out_dir`` is refused unless
    ``overwrite`` (then it is replaced as a whole only once the new content is complete).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(out, "folder exists and is not empty (choose another --out or pass --overwrite)")
    parent = out.absolute().parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True)
        except OSError as e:
            raise InputError(parent, f"cannot create folder ({e.strerror})") from None
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private (0700); the result is a normal folder
    try:
        yield tmp
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
            os.replace(out, old / "x")
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
