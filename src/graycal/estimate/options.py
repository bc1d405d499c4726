"""The options of one calibration run, nested by the stage that owns them.

``CalibrateOptions()`` is what ``graycal calibrate`` runs with its defaults: the CLI only parses
its flags into these records, so ``graycal.calibrate(recording)`` and the command line give
the same calibration. Each stage's own record is nested as it is (``FilterOptions`` for the
UKF, ``RefineOptions`` for the batch refinement, ``SelfCheckOptions``); how the noise is found
is :class:`NoiseOptions`, whose :class:`NoiseMode` decides which stages estimate which
densities.

Four fields of the nested records are the pipeline's, not the user's, and are overwritten:
``filter.fixed`` (from ``fixed``), ``filter.motion`` (from ``motion``, measured on the IMU
samples when None), ``refine.variance_components`` (from ``noise``) and
``refine.walk_in_background`` (from ``jobs``); ``filter.priors`` is replaced by the
initialisation's when the run starts from the data alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

from graycal.estimate.batch.refine import RefineOptions
from graycal.estimate.filter.calib_filter import FilterOptions, MotionPrior
from graycal.estimate.noise_id import MOTION, PARAMETERS
from graycal.estimate.self_check import SelfCheckOptions
from graycal.estimate.state.calibration_blocks import PriorSigmas
from graycal.models.params import NoiseParams


class NoiseMode(str, Enum):
    """Which stage estimates the IMU noise densities (docs/method.md §2, §2b).

    - ``IDENTIFY``: the refinement re-estimates them from its own residuals (variance
      components), the filter runs at the starting densities; without a refinement the
      filter-likelihood identification does it instead.
    - ``IDENTIFY_FILTER``: the filter-likelihood identification first, then variance
      components; both estimates are reported.
    - ``FILTER_LIKELIHOOD``: the filter-likelihood identification alone (the reference
      experiments' method); the refinement keeps its densities.
    - ``FIXED``: the starting densities as they are.
    """

    IDENTIFY = "identify"
    IDENTIFY_FILTER = "identify-filter"
    FILTER_LIKELIHOOD = "filter-likelihood"
    FIXED = "fixed"


_FILTER_SEARCH = (NoiseMode.IDENTIFY_FILTER, NoiseMode.FILTER_LIKELIHOOD)


@dataclass(frozen=True)
class NoiseOptions:
    """How the noise is found: the mode, the densities to start from (or to keep), and whether
    the corners' noise and the motion prior's densities are estimated too."""

    mode: NoiseMode = NoiseMode.IDENTIFY
    start: NoiseParams = field(default_factory=NoiseParams)
    identify_pixel_noise: bool = True  # the corners' noise: variance components, and the filter search where it runs
    identify_motion: bool = False  # the motion prior's densities in the filter search (a nuisance)

    def __post_init__(self):
        object.__setattr__(self, "mode", NoiseMode(self.mode))

    @classmethod
    def fixed(cls, noise: NoiseParams) -> NoiseOptions:
        """``noise`` as it is, the corners' noise too."""
        return cls(NoiseMode.FIXED, noise, identify_pixel_noise=False)

    def filter_likelihood(self, refine: bool) -> bool:
        """Whether the filter-likelihood identification runs (before the filter's own run)."""
        return self.mode in _FILTER_SEARCH or (self.mode is NoiseMode.IDENTIFY and not refine)

    def filter_parameters(self) -> tuple[str, ...]:
        """The densities the filter-likelihood identification searches over."""
        pixel = self.identify_pixel_noise and self.mode in _FILTER_SEARCH
        return PARAMETERS + (("pixel_noise_std_px",) if pixel else ()) + (MOTION if self.identify_motion else ())

    def variance_components(self) -> tuple[str, ...]:
        """The noise groups the refinement re-estimates from its residuals."""
        corners = self.identify_pixel_noise and self.mode is not NoiseMode.FILTER_LIKELIHOOD
        imu = self.mode in (NoiseMode.IDENTIFY, NoiseMode.IDENTIFY_FILTER)
        return (("corners",) if corners else ()) + (("gyro", "accel") if imu else ())

    def identified(self, noise: NoiseParams, refine: bool) -> NoiseOptions:
        """The options of a run at densities another run has identified (a rig's other
        cameras): ``noise`` as the start, no filter-likelihood search, the same groups for the
        refinement."""
        if not self.filter_likelihood(refine):
            return replace(self, start=noise)
        if self.mode is NoiseMode.IDENTIFY_FILTER:
            return replace(self, mode=NoiseMode.IDENTIFY, start=noise)
        return replace(NoiseOptions.fixed(noise), identify_motion=self.identify_motion)


@dataclass(frozen=True)
class CalibrateOptions:
    """One calibration run (module docstring). ``refine=None`` skips the batch refinement."""

    camera: str = "cam0"
    fixed: tuple[str, ...] | None = None  # blocks held fixed; None: the camera model's default
    noise: NoiseOptions = field(default_factory=NoiseOptions)
    motion: MotionPrior | None = None  # None: from the IMU samples (init.motion_density), at least MotionPrior()
    filter: FilterOptions = field(default_factory=lambda: FilterOptions(keep_S=False))
    refine: RefineOptions | None = field(default_factory=RefineOptions)
    self_check: SelfCheckOptions = field(default_factory=SelfCheckOptions)
    jobs: int = 0  # processes for noise identification and a rig's cameras (0: all cores)

    @property
    def filter_likelihood(self) -> bool:
        """Whether this run identifies the noise by the filter's likelihood first."""
        return self.noise.filter_likelihood(self.refine is not None)

    @property
    def variance_components(self) -> tuple[str, ...]:
        return self.noise.variance_components()

    def with_priors(self, priors: PriorSigmas) -> CalibrateOptions:
        return replace(self, filter=replace(self.filter, priors=priors))

    def refine_options(self) -> RefineOptions:
        """The refinement's options with the pipeline's fields: the noise groups, and the random
        walk's probes in a second process unless ``jobs == 1``."""
        assert self.refine is not None, "no refinement in these options"
        return replace(self.refine, variance_components=self.variance_components, walk_in_background=self.jobs != 1)
