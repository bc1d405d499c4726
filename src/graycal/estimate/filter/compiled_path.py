"""The filter's two computing paths behind one interface (``Stepper``): the compiled IMU-rate
kernels (``kernels``, when numba is there) and the plain-numpy twin (``CalibrationModel`` +
``ukf.update``), which give the same results. A camera model projects through the compiled
kernel when its class says so (``CameraModel.has_compiled_projection``)."""

from __future__ import annotations

import numpy as np

from graycal.estimate.filter import kernels, ukf
from graycal.estimate.filter.calib_model import ORDER, CalibrationModel
from graycal.estimate.state.layout import StateLayout

_NO_INNOVATION = np.zeros(0)


class ImuKernel:
    """Arguments of ``kernels.imu_step`` for one layout, and the per-step constants by Δ."""

    def __init__(self, layout: StateLayout, model: "CalibrationModel", w: ukf.UkfWeights, reads: np.ndarray):
        L = layout
        assert ORDER == 4 and (
            L.storage_slice("R_W_I").start,
            L.storage_slice("omega_I").start,
            L.storage_slice("zeta_I").stop,
        ) == (
            kernels.S_R,
            kernels.S_OMEGA,
            kernels.S_END,
        ), "the kernels index order-4 motion chains at the start of the state"
        fixed = [(n, np.asarray(v, dtype=float).reshape(-1)) for n, v in L.fixed.items()]
        self.S = L.storage_size
        self.xa = np.zeros(self.S + sum(v.size for _, v in fixed))
        off = {}
        o = self.S
        for n, v in fixed:
            self.xa[o : o + v.size] = v
            off[n] = o
            o += v.size
        self._fixed_off = off
        pos_of = {int(t): i for i, t in enumerate(reads)}
        q_s, q_pos = [], []
        for n in CalibrationModel.IMU_READS:
            if n in L:
                q_s.append(L.storage_slice(n).start)
                q_pos.append(pos_of[L.tangent_slice(n).start])
            else:
                q_s.append(off[n])
                q_pos.append(-1)
        self.q_s, self.q_pos = np.array(q_s, dtype=np.int64), np.array(q_pos, dtype=np.int64)
        kinds = {"vec": 0, "rot": 1, "dir": 2}
        self.blk = (
            np.array([kinds[b.kind] for b in L.blocks], dtype=np.int64),
            np.array([L.storage_slice(b.name).start for b in L.blocks], dtype=np.int64),
            np.array([L.tangent_slice(b.name).start for b in L.blocks], dtype=np.int64),
            np.array([b.tangent for b in L.blocks], dtype=np.int64),
        )
        self.rw_t = np.array([sl.start for sl, _ in model.bias_rw], dtype=np.int64)
        self.rw_q = np.array([q for _, q in model.bias_rw], dtype=float)
        self.model, self.w, self.reads = model, w, reads

    def constants(self, dt: float):
        m = self.model.motion
        return kernels.chain_constants(dt, m.snap_density**2, m.angular_snap_density**2)

    def boxplus(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x ⊞ dx`` for the whole state (compiled; same as ``layout.boxplus``)."""
        xa = np.concatenate([x, self.xa[self.S :]])
        kernels.boxplus_all(xa, dx, *self.blk)
        return xa[: self.S]

    def predict(self, P: np.ndarray, dt: float) -> None:
        """Motion step of ``xa`` and ``P`` in place."""
        if dt > 0.0:
            Q_tr, Q_rot, T, wts = self.constants(dt)
            kernels.predict(self.xa, P, dt, Q_tr, Q_rot, T, wts, self.rw_t, self.rw_q)

    def camera_h(self, layout: StateLayout):
        """A measurement function for ``ukf.update`` that projects with the compiled kernel
        (models whose class has ``has_compiled_projection``), or None for the others."""
        cls = self.model.cam_cls
        if not cls.has_compiled_projection:
            return None
        L = layout
        off = self._fixed_off
        q_s, q_pos = [], []
        for n in CalibrationModel.CAMERA_READS:
            if n in L:
                q_s.append(L.storage_slice(n).start)
                q_pos.append(L.tangent_slice(n).start)  # full-tangent position (D is full width)
            else:
                q_s.append(off[n])
                q_pos.append(-1)
        q_s, q_pos = np.array(q_s, dtype=np.int64), np.array(q_pos, dtype=np.int64)
        n_focal, n_dist = len(cls.intrinsic_names) - 2, len(cls.distortion_names)

        def make(t_ref, t_cam, uv, p_W):
            def h(sp):
                xa = self.xa
                if not np.shares_memory(sp.x, self.xa):
                    xa = self.xa.copy()  # an iterated update linearises around another point
                    xa[: self.S] = sp.x
                return kernels.camera_predict(xa, sp.D, q_s, q_pos, n_focal, n_dist, t_ref, t_cam, uv, p_W)

            return h

        return make

    def step(self, P: np.ndarray, dt: float, z: np.ndarray) -> tuple[float, float]:
        Q_tr, Q_rot, T, wts = self.constants(max(dt, 0.0))
        w = self.w
        return kernels.imu_step(
            self.xa,
            P,
            dt,
            Q_tr,
            Q_rot,
            T,
            wts,
            self.rw_t,
            self.rw_q,
            z,
            self.model.R_imu,
            w.wm,
            w.wc,
            w.c,
            self.reads,
            self.q_s,
            self.q_pos,
            self.model.g,
            *self.blk,
        )


class Stepper:
    """The filter's two paths behind one interface: the compiled IMU-rate kernels
    (``ImuKernel``) when numba is there, else the plain-numpy twin (``CalibrationModel`` +
    ``ukf.update``). The current state is ``self.x``. Every method returns the new ``P``: the
    compiled path updates ``P`` (and the storage behind ``self.x``) in place and returns the
    same array, the numpy path returns new arrays; callers always use what is returned."""

    def __init__(
        self,
        layout: StateLayout,
        model: CalibrationModel,
        w_imu: ukf.UkfWeights,
        imu_reads: np.ndarray,
        x: np.ndarray,
        compiled: bool,
    ):
        self.layout, self.model, self.w_imu, self.imu_reads = layout, model, w_imu, imu_reads
        self.kern = ImuKernel(layout, model, w_imu, imu_reads) if compiled else None
        self.camera_h = self.kern.camera_h(layout) if self.kern is not None else None
        self.boxplus = self.kern.boxplus if self.kern is not None else None
        self.set_x(x)

    def set_x(self, x: np.ndarray) -> None:
        """Take ``x`` as the state (compiled path: copied into the kernel's storage, viewed)."""
        if self.kern is not None:
            self.kern.xa[: self.kern.S] = x
            x = self.kern.xa[: self.kern.S]
        self.x = x

    def imu(self, P: np.ndarray, dt: float, z: np.ndarray, t_s: float) -> tuple[np.ndarray, ukf.StepRecord]:
        """Predict by ``dt`` and update with the IMU sample ``z``."""
        m = self.model
        if self.kern is not None:
            try:
                nis, logdet = self.kern.step(P, dt, z)
                return P, ukf.StepRecord(t_s, None, _NO_INNOVATION, None, float(nis), float(logdet), 6)
            except np.linalg.LinAlgError:  # lost definiteness: redo the update the robust way
                xn, P, r = ukf.update(
                    self.layout,
                    np.array(self.x),
                    P,
                    z,
                    m.imu,
                    m.R_imu,
                    self.w_imu,
                    t_s=t_s,
                    keep_S=False,
                    reads=self.imu_reads,
                )
                self.kern.xa[: self.kern.S] = xn
                return P, r
        x, P = m.predict(self.x, P, dt)
        self.x, P, r = ukf.update(
            self.layout, x, P, z, m.imu, m.R_imu, self.w_imu, t_s=t_s, keep_S=False, reads=self.imu_reads
        )
        return P, r

    def predict(self, P: np.ndarray, dt: float) -> np.ndarray:
        """Motion step by ``dt``."""
        if self.kern is not None:
            self.kern.predict(P, dt)
            return P
        self.x, P = self.model.predict(self.x, P, dt)
        return P

    def projection(self, t_ref: float, t_cam: float, uv: np.ndarray, p_W: np.ndarray):
        """Measurement function of one frame's corners for ``ukf.update``."""
        if self.camera_h is not None:
            return self.camera_h(t_ref, t_cam, uv, p_W)
        return lambda sp: self.model.project(sp, t_ref, t_cam, uv, p_W)
