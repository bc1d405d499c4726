"""Golden files of ``calibration.json``: a refactor that must change no number is checked by
comparing what a run writes with a file written before it (``tests/data/golden/``).

The comparison is exact on the structure (the same keys in the same order, the same list
lengths), on strings, booleans and integers, and relative on floats: ``GOLDEN_RTOL``, 1e-5 by
default, so that another BLAS's rounding passes (OpenBLAS with one thread instead of two moves
the least-determined numbers, the unconfirmed random walks, by up to 2e-7);
``GRAYCAL_GOLDEN_RTOL=1e-9`` checks a refactor on the machine and settings that wrote the
files. Wall-clock times are left out, and a dataset's path is compared by its last part.
``GRAYCAL_WRITE_GOLDEN=1`` rewrites the files instead of comparing (after a change that is
meant to change numbers, with the reason in the commit).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
GOLDEN_RTOL = float(os.environ.get("GRAYCAL_GOLDEN_RTOL", "1e-5"))
_CLOCK_KEYS = {"timings_s", "total_runtime_s", "filter_runtime_s", "runtime_s", "noise_id_runtime_s"}
_PATH_KEYS = {"source"}  # the dataset's path: compared by its last part (the tests' folders move)


def _differences(got, want, where: str, rtol: float, out: list[str]) -> None:
    if isinstance(want, dict):
        if not isinstance(got, dict) or list(got) != list(want):
            out.append(f"{where}: keys {list(got) if isinstance(got, dict) else type(got)} != {list(want)}")
            return
        for k, v in want.items():
            if k in _PATH_KEYS and isinstance(v, str) and isinstance(got[k], str):
                _differences(Path(got[k]).name, Path(v).name, f"{where}/{k}", rtol, out)
            elif k not in _CLOCK_KEYS:
                _differences(got[k], v, f"{where}/{k}", rtol, out)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            out.append(f"{where}: list of {len(got) if isinstance(got, list) else type(got)} != {len(want)}")
            return
        for i, (g, w) in enumerate(zip(got, want)):
            _differences(g, w, f"{where}[{i}]", rtol, out)
    elif isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        if math.isnan(want):
            if not math.isnan(got):
                out.append(f"{where}: {got!r} != nan")
        elif not math.isclose(got, want, rel_tol=rtol, abs_tol=rtol * 1e-12):
            out.append(f"{where}: {got!r} != {want!r} (relative {abs(got - want) / max(abs(want), 1e-300):.1e})")
    elif type(got) is not type(want) or got != want:
        out.append(f"{where}: {got!r} != {want!r}")


def differences(got_path: Path, want_path: Path, rtol: float, leave_out: tuple[str, ...] = ()) -> list[str]:
    """Where two calibration.json files differ (module doc), ``leave_out`` keys not compared."""
    got, want = (json.loads(Path(p).read_text()) for p in (got_path, want_path))
    for d in (got, want):
        for key in leave_out:
            d.get("diagnostics", {}).pop(key, None)
    out: list[str] = []
    _differences(got, want, Path(want_path).name, rtol, out)
    return out


def assert_matches_golden(path: Path, name: str, rtol: float | None = None) -> None:
    """``path`` (a written calibration.json) equals ``tests/data/golden/<name>`` (module doc)."""
    target = GOLDEN / name
    if os.environ.get("GRAYCAL_WRITE_GOLDEN") == "1":
        GOLDEN.mkdir(parents=True, exist_ok=True)
        target.write_text(Path(path).read_text())
        return
    out = differences(path, target, GOLDEN_RTOL if rtol is None else rtol)
    assert not out, f"{len(out)} differences from the golden file, first ones:\n" + "\n".join(out[:15])


def file_diagnostics(cal) -> dict:
    """``cal``'s diagnostics as ``calibration.json`` carries them (the typed run record through
    the one serialiser), for tests that check the file's keys."""
    from graycal.data.calibration_json import calibration_to_dict

    return calibration_to_dict(cal)["diagnostics"]
