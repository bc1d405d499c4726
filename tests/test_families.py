"""End to end on the families a new user's recordings resemble (``sim.families``): calibrated
from the data alone with the defaults (``evaluate.studies.family_run``), each run is right -
every parameter within 3.5 sigma, rotation < 1 deg, delay < 5 ms, the self-check passed.
The full tables (20 seeds per family) are in docs/results/montecarlo-20-*-family.md."""

import pytest

from graycal.evaluate.studies import family_run


@pytest.mark.slow
@pytest.mark.parametrize(
    "family, seed",
    [
        ("wild", 4),  # rolling shutter, 58 s: diverged in its first second from a line delay of 0
        ("wild", 5),  # rolling shutter, 19 s
        ("wild", 3),  # global shutter, 29 s, the target often out of view
        ("short", 0),
        ("short", 1),
    ],
)
def test_a_family_recording_is_calibrated_right_with_the_defaults(family, seed):
    r = family_run(family, seed)
    assert r["verdict"] == "right", (r["scenario"], r["verdict"], r["worst"], r["worst_z"], r["reasons"])
