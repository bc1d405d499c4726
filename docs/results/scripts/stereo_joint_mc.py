"""Simulated stereo Monte Carlo (docs/results/montecarlo-20-stereo-joint.md): the reference
scenario with its second camera (60 s), every seed calibrated jointly (one refinement) and
each camera separately, both with the principal points estimated (--fix none: camera 1's is
4 px off the image centre, where pinhole-radial would hold it). One JSON line per seed.

    python docs/results/scripts/stereo_joint_mc.py FIRST_SEED END_SEED OUT.jsonl
"""

import json
import sys
import time
from dataclasses import replace

import numpy as np

from graycal.estimate.joint import calibrate_rig
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.evaluate.errors import calibration_errors
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def rel(c1, c0):
    return c1.T_C_I @ np.linalg.inv(c0.T_C_I)


def main(a: int, b: int, out: str) -> None:
    opts = CalibrateOptions(jobs=1, fixed=())
    for seed in range(a, b):
        rec, truth = simulate(REFERENCE, seed=seed, stereo=True)
        Tt = rel(truth.cameras["cam1"], truth.cameras["cam0"])
        t = time.time()
        runs = calibrate_rig(rec, ["cam0", "cam1"], opts)
        row = {"seed": seed, "joint_s": time.time() - t}
        for cam, cal, _ in runs:
            errs = calibration_errors(cal, truth, cam).items()
            z = {k: abs(e - tr) / sd for k, (tr, e, sd) in errs if np.isfinite(sd) and sd > 0}
            k = max(z, key=z.get)
            check = cal.diagnostics["self_check"]
            row[cam] = {"worst": k, "z": z[k], "passed": check["passed"], "reasons": check["reasons"], "nz": len(z)}
        link = runs[0][1].diagnostics["rig"]["links"][0]
        T = np.array(link["T_cn_cnm1"])
        dr = so3.log(Tt[:3, :3].T @ T[:3, :3])
        dt = T[:3, 3] - Tt[:3, 3]
        zl = np.r_[dr / np.array(link["rotation_std_rad"]), dt / np.array(link["translation_std_m"])]
        row["link"] = {
            "rot_deg": float(np.rad2deg(np.linalg.norm(dr))),
            "trans_mm": float(1e3 * np.linalg.norm(dt)),
            "z": zl.tolist(),
        }
        t = time.time()
        sep = {c: calibrate(rec, replace(opts, camera=c))[0].cameras[c] for c in ("cam0", "cam1")}
        row["separate_s"] = time.time() - t
        Ts = rel(sep["cam1"], sep["cam0"])
        row["separate_link"] = {
            "rot_deg": float(np.rad2deg(np.linalg.norm(so3.log(Tt[:3, :3].T @ Ts[:3, :3])))),
            "trans_mm": float(1e3 * np.linalg.norm(Ts[:3, 3] - Tt[:3, 3])),
        }
        with open(out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(seed, row["cam0"]["z"], row["cam1"]["z"], row["link"], row["separate_link"], flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])
