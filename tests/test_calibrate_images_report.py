"""graycal calibrate on rendered rolling-shutter AprilGrid images in a read-only dataset:
detection, calibration and a report.html with the promised structure; the dataset unchanged."""

from __future__ import annotations

import base64
import dataclasses as dc
import json
import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import cv2

from graycal.data.asl_folder import write_asl_folder
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import render_recording, simulate


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.imgs, self.h2, self._in_h2, self.th = [], [], [], False, []
        self._in_th = False

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        self._in_h2 = tag == "h2"
        self._in_th = tag == "th"

    def handle_data(self, data):
        if self._in_h2:
            self.h2.append(data.strip())
        if self._in_th:
            self.th.append(data.strip())

    def handle_endtag(self, tag):
        self._in_h2 = self._in_h2 and tag != "h2"
        self._in_th = self._in_th and tag != "th"


def run_on_read_only(folder: Path, args: list) -> subprocess.CompletedProcess:
    """``args`` run with ``folder`` read-only: by its permission bits for an ordinary user; for
    root, whom they do not stop, in a mount namespace where ``folder`` is a read-only bind mount."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [folder, *folder.rglob("*")]}
        for p in modes:
            p.chmod(modes[p] & ~0o222)
        try:
            return subprocess.run(args, capture_output=True, text=True)
        finally:
            for p, m in sorted(modes.items(), key=lambda kv: len(kv[0].parts)):
                p.chmod(m)
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True) if shutil.which("unshare") else None
    if probe is None or probe.returncode != 0:  # root without mount namespaces: writable, but the caller's
        return subprocess.run(args, capture_output=True, text=True)  # snapshot still sees any write
    mount = f'mount --bind {folder} {folder} && mount -o remount,bind,ro {folder} && exec "$@"'
    return subprocess.run(["unshare", "-m", "sh", "-c", mount, "sh", *map(str, args)], capture_output=True, text=True)


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


def test_calibrate_rendered_aprilgrid_images_end_to_end(tmp_path):
    sc = REFERENCE.replace(
        duration_s=12.0,
        target=dc.replace(REFERENCE.target, kind="aprilgrid", rows=6, cols=6, spacing_m=0.088),
        camera=dc.replace(
            REFERENCE.camera, resolution=(640, 480), intrinsics=(350.0, 320.0, 240.0), line_delay_s=83.6e-6
        ),
        render=dc.replace(REFERENCE.render, supersample=2, texture_m_per_px=0.0008),
    )
    rec, truth = simulate(sc, seed=5)
    ds = write_asl_folder(render_recording(sc, rec, truth, seed=5), tmp_path / "ds", truth)
    out = tmp_path / "out"
    before = _snapshot(ds)
    r = run_on_read_only(
        ds,
        [
            sys.executable,
            "-m",
            "graycal.cli",
            "calibrate",
            ds,
            "--noise",
            "fixed",
            "--camera-model",
            "pinhole-radial",
            "--show-detections",
            "5",
            "--out",
            out,
        ],
    )
    assert r.returncode == 0, r.stderr
    assert _snapshot(ds) == before  # nothing written into the user's data, no cache beside it
    shown = sorted((out / "detections" / "cam0").glob("*.png"))  # what the detector found, drawn
    assert len(shown) == 5 and all(cv2.imread(str(f)).shape == (480, 640, 3) for f in shown)
    assert "Detected corners on frames spread over the recording" in (out / "report.html").read_text()
    assert sorted(p.name for p in out.iterdir() if p.is_file()) == [
        "calibration.json",
        "camchain-imucam.yaml",
        "imu.yaml",
        "kalibr_imu_chain.yaml",
        "report.html",
    ]
    d = json.loads((out / "calibration.json").read_text())
    cam = d["cameras"]["cam0"]
    assert d["diagnostics"]["corners"] == {"cam0": "detected"}
    assert abs(cam["timeshift_cam_imu_s"] - 0.1) < 2e-3
    assert abs(cam["line_delay_s"] - 83.6e-6) < 3e-6
    assert abs(cam["intrinsics"][0] - 350.0) < 2.0
    page = _Page()
    page.feed((out / "report.html").read_text())
    assert "cam0 - IMU" in page.h2 and "Noise" in page.h2
    assert {"parameter", "estimate", "1σ", "truth"} <= set(page.th)
    pngs = [s for s in page.imgs if s.startswith("data:image/png;base64,")]
    assert len(pngs) >= 5 and len(pngs) == len(page.imgs)  # self-contained: nothing linked
    for s in pngs:
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    # the figures show the final refinement, whose numbers are the console's (calibration.json)
    text = (out / "report.html").read_text()
    rms = d["diagnostics"]["reprojection_rms_px"]
    assert f"Reprojection residuals of the final refinement: rms {rms:.3f} px" in text
    assert f"reprojection rms {rms:.3f} px (final refinement)" in text
    assert "IMU residuals" in page.h2 and "Reprojection error over time" in text
