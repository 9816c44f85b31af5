"""The depth camera's noise generator (services/sim/kernels.py `standard_normal`): a
counter-based ziggurat on splitmix64, seeded with one word of the trial's generator per
frame. Deterministic, the same item whichever range asks for it, and a standard normal:
moments, a Kolmogorov-Smirnov test, a chi-square over bins out to the tails beyond 5 sigma.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim import kernels
from services.sim.raycast import Raycaster
from shared.config import load_chair
from shared.scenario import load_scenario
from shared.types import Pose2D

ZIG = kernels.ZIGGURAT


def _normals(seed: int, n: int) -> np.ndarray:
    return kernels.standard_normal(np.uint64(seed), 0, n, ZIG).astype(np.float64)


def _cdf(t: float) -> float:
    return 0.5 * math.erfc(-t / math.sqrt(2.0))


def test_seeded_and_counter_based() -> None:
    """Same seed, same stream; another seed, another; any [lo, hi) is that slice of it
    (odd and even ends: two items a 64-bit word)."""
    a = kernels.standard_normal(np.uint64(3), 0, 2001, ZIG)
    np.testing.assert_array_equal(a, kernels.standard_normal(np.uint64(3), 0, 2001, ZIG))
    assert not np.array_equal(a, kernels.standard_normal(np.uint64(4), 0, 2001, ZIG))
    for lo, hi in (
        (333, 777),
        (334, 777),
        (333, 778),
        (1, 2),
        (2, 3),
        (5, 5),
        (4, 4),
        (7, 8),
        (0, 2001),
    ):
        np.testing.assert_array_equal(kernels.standard_normal(np.uint64(3), lo, hi, ZIG), a[lo:hi])
    assert np.isfinite(a).all()


def test_tables_are_the_ziggurat() -> None:
    """Every layer's box has the same area V, the top one closes at x = 0, and each accept
    bound is the next layer's width in 23-bit units."""
    k, w, f = ZIG[0, :-1], ZIG[1, :-1] * 2.0**23, ZIG[2]
    v = 0.00492867323399
    x = np.append(w, 0.0)
    areas = x[1:-1] * (f[2:] - f[1:-1])  # layers 1..255
    np.testing.assert_allclose(areas, v, rtol=1e-8)
    assert x[0] * f[1] == pytest.approx(v, rel=1e-12)  # the base strip: V / f(R) wide
    np.testing.assert_array_equal(k, np.floor(x[1:] / x[:-1] * 2.0**23))
    assert f[-1] == 1.0 and x[1] == kernels.ZIGGURAT_R


def test_moments_and_kolmogorov_smirnov() -> None:
    n = 4_000_000
    x = _normals(11, n)
    se = 1.0 / math.sqrt(n)
    assert abs(x.mean()) < 5.0 * se
    assert abs(x.var() - 1.0) < 5.0 * math.sqrt(2.0) * se
    assert abs((x**3).mean()) < 5.0 * math.sqrt(15.0) * se  # skewness
    assert abs((x**4).mean() - 3.0) < 5.0 * math.sqrt(96.0) * se  # excess kurtosis
    y = np.sort(x[:1_000_000])
    m = len(y)
    cdf = np.frompyfunc(_cdf, 1, 1)(y).astype(np.float64)
    d = max((np.arange(1, m + 1) / m - cdf).max(), (cdf - np.arange(m) / m).max())
    assert d * math.sqrt(m) < 1.95  # Kolmogorov's distribution: p = 0.001


def test_chi_square_out_to_the_tails() -> None:
    """2e7 items in bins down to 1e-7 of the mass (beyond 5 sigma), each side of the
    layer boundaries and of R, where the tail's own method takes over."""
    r = kernels.ZIGGURAT_R
    inner = [0.0, 1.0, 2.0, 2.5, 3.0, 3.25, 3.5, r, 3.8, 4.0, 4.5, 5.0]
    edges = np.array([-np.inf] + [-e for e in inner[:0:-1]] + inner + [np.inf])
    counts = np.zeros(len(edges) - 1)
    for seed in (21, 22):
        counts += np.histogram(_normals(seed, 10_000_000), edges)[0]
    cum = [0.0 if e == -np.inf else 1.0 if e == np.inf else _cdf(e) for e in edges]
    expected = np.diff(cum) * counts.sum()
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 53.0  # 23 degrees of freedom: p = 0.0003
    beyond4 = counts[:3].sum() + counts[-3:].sum()  # |x| > 4
    want = 2.0 * (1.0 - _cdf(4.0)) * counts.sum()  # 1267
    assert abs(beyond4 - want) < 5.0 * math.sqrt(want)
    assert counts[0] + counts[-1] >= 3  # |x| > 5: some 11 expected (10 here), the tail not cut


def test_one_word_of_the_trial_generator_a_frame_the_same_noise_both_paths() -> None:
    """`depth` (float32) and `depth_mm` draw the same noise from one 64-bit word of the
    generator a frame (then the dropout, as before)."""
    scn = load_scenario("paper-course")
    rc = Raycaster(scn, load_chair(), scale=0.25)
    pose = Pose2D(*scn.start)
    rng = np.random.default_rng(5)
    z = rc.depth(pose, rng)
    state = rng.bit_generator.state
    mm = rc.depth_mm(pose, np.random.default_rng(5))
    np.testing.assert_array_equal(mm, np.rint(z * 1000.0).astype(np.uint16))
    ref = np.random.default_rng(5)
    seed = np.uint64(ref.bit_generator.random_raw())
    y0, y1 = rc._live_rows
    w = rc.camera.width
    clean = rc.depth(pose)
    noise = kernels.standard_normal(seed, y0 * w, y1 * w, ZIG).reshape(y1 - y0, w)
    kept = (clean[y0:y1] > 0) & (z[y0:y1] > 0)
    sigma = np.float32(rc.camera.noise_sigma_at_1m)
    c = clean[y0:y1]
    want = c + (noise * c * sigma) * c
    np.testing.assert_allclose(z[y0:y1][kept], want[kept], rtol=1e-6)
    other = np.random.default_rng(5)
    other.bit_generator.random_raw()
    if rc.camera.dropout > 0.0:
        from services.sim.raycast import _dropout_index

        _dropout_index(other, z.size, rc.camera.dropout)
    assert other.bit_generator.state == state
