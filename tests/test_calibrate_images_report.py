"""graycal calibrate on rendered rolling-shutter AprilGrid images: detection, calibration and
a report.html with the promised structure."""

from __future__ import annotations

import base64
import dataclasses as dc
import json
import subprocess
import sys
from html.parser import HTMLParser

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
    r = subprocess.run(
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
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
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
