"""N-link discretization (eq. 7–13), planar chain, DH forward kinematics (Table 3.2)
and the first-harmonic fit, each against an independent expectation."""

from dataclasses import dataclass

import numpy as np
import pytest

from fishdrake.kinematics import (BASE_MODES, THESIS_DH_ALPHAS, discretize, dh_forward_kinematics,
                                  fit_first_harmonic, period_times, planar_chain_points,
                                  planar_chain_velocities, servo_to_dh)
from fishdrake.species import SPECIES_NAMES, get_species
from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M
from fishdrake.waves import BodyWave, CarangiformWave


@dataclass(frozen=True)
class PolynomialWave(BodyWave):
    """A user wave h = s·(x − x0) + a·(x − x0)², still in time: shapes with closed-form areas."""

    slope: float = 0.0
    curvature: float = 0.0  # a [1/m]
    tail_start_m: float = 0.25
    domain_end_m: float = 0.5
    frequency_hz: float = 1.0

    def h(self, x, t):
        u = np.asarray(x, dtype=float) - self.tail_start_m
        return (self.slope * u + self.curvature * u**2) + 0.0 * np.asarray(t, dtype=float)

    def dh_dt(self, x, t):
        return 0.0 * self.h(x, t)

    def dh_dx(self, x, t):
        u = np.asarray(x, dtype=float) - self.tail_start_m
        return self.slope + 2 * self.curvature * u + 0.0 * np.asarray(t, dtype=float)


@dataclass(frozen=True)
class TruncatedWave(CarangiformWave):
    """A user wave that claims the whole body but returns NaN beyond ``defined_to_m``."""

    defined_to_m: float = 0.40

    def h(self, x, t):
        value = super().h(x, t)
        return np.where(np.asarray(x) > self.defined_to_m, np.nan, value)


def _random_lengths(rng, n, tail_length):
    """n lengths that fit: a random split of 50–99 % of the tail, each ≥ 30 mm (so a pinned
    first link reaches the wave, which is up to 25 mm off the rig's axis at the tail's start)."""
    floor = 0.030
    spare = tail_length * rng.uniform(0.5, 0.99) - n * floor
    assert spare > 0
    return floor + rng.dirichlet(np.ones(n) * 2.0) * spare


CASES = [(name, n, base, seed) for name in SPECIES_NAMES for n in (1, 2, 3, 4, 5)
         for base in BASE_MODES for seed in (0,)]


@pytest.mark.parametrize("name, n, base, seed", CASES)
def test_links_keep_their_length_and_joints_lie_on_the_wave(name, n, base, seed):
    wave = get_species(name).wave
    rng = np.random.default_rng(100 * n + seed + (7 if base == "pinned" else 0))
    lengths = _random_lengths(rng, n, wave.tail_length_m)
    times = np.concatenate([period_times(wave, 40), rng.uniform(-3, 3, 10)])
    chain = discretize(wave, lengths, times, base=base)

    assert chain.points.shape == (times.size, n + 1, 2)
    link_vectors = np.diff(chain.points, axis=1)
    np.testing.assert_allclose(np.linalg.norm(link_vectors, axis=-1), np.broadcast_to(lengths, (times.size, n)),
                               rtol=0, atol=1e-9)
    x, y = chain.points[..., 0], chain.points[..., 1]
    on_wave = wave.h(x, times[:, None])
    np.testing.assert_allclose(y[:, 1:], on_wave[:, 1:], rtol=0, atol=1e-9)
    # The base: on the wave when it follows it, on the rig's axis when pinned.
    np.testing.assert_allclose(x[:, 0], wave.tail_start_m, rtol=0, atol=0)
    np.testing.assert_allclose(y[:, 0], on_wave[:, 0] if base == "follow" else 0.0, rtol=0, atol=1e-12)
    # Each end is downstream of its base (the first intersection downstream, eq. 8).
    assert np.all(link_vectors[..., 0] > 0)
    # Angles: γ from atan2 of each link's rise over run (eq. 9 corrected); θ relative (eq. 11–13);
    # the planar chain of eq. (10) rebuilds the same points from θ.
    np.testing.assert_allclose(chain.gamma, np.arctan2(link_vectors[..., 1], link_vectors[..., 0]), atol=1e-12)
    np.testing.assert_allclose(np.cumsum(chain.theta, axis=1), chain.gamma, atol=1e-12)
    np.testing.assert_allclose(planar_chain_points(chain.theta, lengths, chain.points[:, :1, :]), chain.points,
                               atol=1e-9)


@pytest.mark.parametrize("name", SPECIES_NAMES)
@pytest.mark.parametrize("base", BASE_MODES)
def test_discretized_velocities_match_finite_differences_in_time(name, base):
    wave = get_species(name).wave
    rng = np.random.default_rng(5)
    lengths = _random_lengths(rng, 4, wave.tail_length_m)
    times = rng.uniform(0, wave.period_s, 25)
    eps = 1e-6
    chain = discretize(wave, lengths, times, base=base)
    ahead = discretize(wave, lengths, times + eps, base=base)
    behind = discretize(wave, lengths, times - eps, base=base)
    fd_points = (ahead.points - behind.points) / (2 * eps)
    fd_theta = (ahead.theta - behind.theta) / (2 * eps)
    fd_gamma = (ahead.gamma - behind.gamma) / (2 * eps)
    speed_scale = np.max(np.abs(fd_points))
    np.testing.assert_allclose(chain.point_velocities, fd_points, rtol=0, atol=1e-5 * speed_scale + 1e-9)
    np.testing.assert_allclose(chain.theta_dot, fd_theta, rtol=0, atol=1e-5 * np.max(np.abs(fd_theta)) + 1e-9)
    np.testing.assert_allclose(chain.gamma_dot, fd_gamma, rtol=0, atol=1e-5 * np.max(np.abs(fd_gamma)) + 1e-9)
    np.testing.assert_allclose(chain.tip_velocity, chain.point_velocities[:, -1], atol=0)
    # The planar chain's velocity formula agrees with the discretization's.
    np.testing.assert_allclose(
        planar_chain_velocities(chain.theta, chain.theta_dot, lengths) + chain.point_velocities[:, :1, :],
        chain.point_velocities, rtol=0, atol=1e-6 * speed_scale + 1e-12)


# ------------------------------------------------------------------ S_sum (eq. 7)


def test_s_sum_of_a_straight_wave_is_zero():
    flat = CarangiformWave(c0=0.0, c1=0.0, c2=0.0)
    chain = discretize(flat, DEFAULT_LINK_LENGTHS_M, period_times(flat, 20))
    assert chain.mean_s_sum == 0.0
    np.testing.assert_allclose(chain.points[..., 1], 0.0, atol=0)
    np.testing.assert_allclose(chain.points[:, -1, 0], flat.tail_start_m + sum(DEFAULT_LINK_LENGTHS_M),
                               rtol=1e-12)


@pytest.mark.parametrize("slope", [0.0, 0.3, -1.2])
def test_s_sum_of_a_line_wave_is_zero(slope):
    wave = PolynomialWave(slope=slope)
    lengths = [0.07, 0.05, 0.04]
    chain = discretize(wave, lengths, np.linspace(0, 1, 5))
    np.testing.assert_allclose(chain.s_sum, 0.0, atol=1e-15)
    # The links lie along the line: each advances L·cos(atan(s)) in x.
    np.testing.assert_allclose(np.diff(chain.points[0, :, 0]), np.array(lengths) / np.hypot(1, slope), rtol=1e-12)


@pytest.mark.parametrize("curvature", [0.8, -2.5])
def test_s_sum_of_a_parabola_with_one_link_is_the_closed_form_segment_area(curvature):
    a, length = curvature, 0.12
    wave = PolynomialWave(curvature=a)
    # The link's end on h = a u²: u² + a² u⁴ = L², so u² = (√(1 + 4a²L²) − 1)/(2a²).
    du = np.sqrt((np.sqrt(1 + 4 * a**2 * length**2) - 1) / (2 * a**2))
    exact = abs(a) / 6 * du**3  # area between a parabola and its chord
    fine = discretize(wave, [length], [0.0], area_points=2001)
    assert fine.points[0, 1, 0] - wave.tail_start_m == pytest.approx(du, rel=1e-12)
    assert fine.s_sum[0] == pytest.approx(exact, rel=1e-6)
    # The default quadrature (65 nodes per link) is within the trapezoid rule's h² = 1/64².
    default = discretize(wave, [length], [0.0])
    assert default.s_sum[0] == pytest.approx(exact, rel=1.0 / 64**2 * 1.01)


def test_mean_s_sum_is_the_mean_over_the_samples():
    wave = get_species("trevally").wave
    chain = discretize(wave, DEFAULT_LINK_LENGTHS_M, period_times(wave, 50))
    assert chain.mean_s_sum == pytest.approx(np.mean(chain.error_area.sum(axis=1)))
    assert np.all(chain.error_area > 0)


def test_period_times_span_one_period_without_the_endpoint():
    wave = CarangiformWave(frequency_hz=0.5)
    t = period_times(wave, 4)
    np.testing.assert_allclose(t, [0.0, 0.5, 1.0, 1.5])


# ---------------------------------------------------------- ostraciiform, DH, fit


@pytest.mark.parametrize("base", BASE_MODES)
def test_ostraciiform_discretization_moves_only_the_caudal_joint(base):
    species = get_species("boxfish")
    wave = species.wave
    times = period_times(wave, 100)
    chain = discretize(wave, DEFAULT_LINK_LENGTHS_M, times, base=base)
    np.testing.assert_allclose(chain.theta[:, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(chain.theta_dot[:, :2], 0.0, atol=1e-9)
    # The caudal link follows eq. (6): θ3 = A sin(2πft + φ), which is also the Table 5.1 drive.
    np.testing.assert_allclose(chain.theta[:, 2], wave.theta(times), atol=1e-9)
    np.testing.assert_allclose(chain.theta, species.drive.positions(times), atol=1e-9)
    np.testing.assert_allclose(chain.theta_dot[:, 2], wave.theta_dot(times), rtol=1e-6, atol=1e-9)


def test_dh_forward_kinematics_equals_the_planar_chain():
    rng = np.random.default_rng(11)
    lengths = np.array(DEFAULT_LINK_LENGTHS_M)
    for _ in range(50):
        theta = rng.uniform(-np.pi, np.pi, 3)
        frames = dh_forward_kinematics(servo_to_dh(theta), lengths, THESIS_DH_ALPHAS)
        positions = np.array([X[:3, 3] for X in frames])
        np.testing.assert_allclose(positions[:, :2], planar_chain_points(theta, lengths), atol=1e-12)
        np.testing.assert_allclose(positions[:, 2], 0.0, atol=1e-12)
        # The last frame's x axis points along the last link, at γ3 = θ1 + θ2 + θ3 in the plane.
        gamma = np.sum(theta)
        np.testing.assert_allclose(frames[-1][:3, 0], [np.cos(gamma), np.sin(gamma), 0.0], atol=1e-12)


def test_dh_forward_kinematics_with_zero_alphas_is_the_planar_chain_for_any_n():
    rng = np.random.default_rng(12)
    for n in (1, 2, 4, 6):
        lengths = rng.uniform(0.02, 0.1, n)
        theta = rng.uniform(-2, 2, n)
        positions = np.array([X[:3, 3] for X in dh_forward_kinematics(theta, lengths)])
        np.testing.assert_allclose(positions[:, :2], planar_chain_points(theta, lengths), atol=1e-12)


def test_first_harmonic_fit_recovers_a_synthetic_sine():
    f = 0.75
    times = np.arange(200) / 200 / f
    offsets = np.array([0.1, -0.05, 0.0])
    amplitudes = np.array([0.3, 0.6, 0.05])
    phases = np.array([-0.4, 2.9, -3.0])
    signal = offsets + amplitudes * np.sin(2 * np.pi * f * times[:, None] + phases)
    # A third harmonic is orthogonal to the first over a whole period: the fit ignores it.
    signal += 0.02 * np.sin(3 * 2 * np.pi * f * times[:, None])
    offset, amplitude, phase = fit_first_harmonic(times, signal, f)
    np.testing.assert_allclose(offset, offsets, atol=1e-12)
    np.testing.assert_allclose(amplitude, amplitudes, atol=1e-12)
    np.testing.assert_allclose(phase, phases, atol=1e-12)


def test_first_harmonic_fit_of_a_harmonic_drive_returns_its_table_5_1_values():
    drive = get_species("trevally").drive
    times = np.linspace(0, drive.period_s, 101)[:-1]
    offset, amplitude, phase = fit_first_harmonic(times, drive.positions(times), drive.frequency_hz[0])
    np.testing.assert_allclose(np.rad2deg(amplitude), [17.6, 17.0, 39.0], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(phase), [-23.0, -35.0, -30.0], atol=1e-9)
    np.testing.assert_allclose(offset, 0.0, atol=1e-12)


# ------------------------------------------------------------------ bad input


@pytest.fixture
def trevally_wave():
    return get_species("trevally").wave


@pytest.mark.parametrize("lengths, message", [
    ([0.1, 0.0, 0.05], r"link 2 has length 0\.0 m; link lengths must be finite and > 0"),
    ([0.1, 0.05, -0.02], r"link 3 has length -0\.02 m"),
    ([np.nan, 0.05], r"link 1 has length nan m"),
    ([0.1, np.inf], r"link 2 has length inf m"),
    ([], r"at least one link length"),
])
def test_bad_link_lengths_name_the_link(trevally_wave, lengths, message):
    with pytest.raises(ValueError, match=message):
        discretize(trevally_wave, lengths, [0.0])


def test_links_too_long_for_the_body_name_the_totals(trevally_wave):
    with pytest.raises(ValueError, match=r"the links total 300\.00 mm but only 252\.54 mm of body"):
        discretize(trevally_wave, [0.1, 0.1, 0.1], [0.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_times_name_the_sample(trevally_wave, bad):
    with pytest.raises(ValueError, match=rf"time sample 2 is {bad!r}; times must be finite"):
        discretize(trevally_wave, DEFAULT_LINK_LENGTHS_M, [0.0, 0.1, bad, 0.3])


def test_a_circle_that_never_meets_the_wave_names_the_link_and_the_time_sample():
    wave = TruncatedWave(defined_to_m=0.40)
    # Links 1 and 2 end before x = 0.40 m at t = 0; link 3's circle only meets NaN.
    with pytest.raises(ValueError, match=r"link 3 \(L = 67\.46 mm\) does not meet the wave at time sample 0 "):
        discretize(wave, [0.08, 0.06, 0.06746], [0.0, 0.2])
    # The whole chain fits where the wave is defined.
    chain = discretize(wave, [0.08, 0.06], [0.0, 0.2])
    assert np.all(chain.points[..., 0] <= 0.40)


def test_a_pinned_base_farther_than_the_first_link_from_the_wave_is_an_error():
    wave = get_species("butterfish").wave
    t = 1.3047  # h(tail start) ≈ −18.5 mm: a pinned 16 mm link cannot reach the wave downstream
    assert abs(wave.h(wave.tail_start_m, t)) > 0.016
    with pytest.raises(ValueError, match=r"link 1 \(L = 16\.00 mm\) does not meet the wave at time sample 1 .*"
                                         r"pinned base is 18\.5\d mm from the wave"):
        discretize(wave, [0.016, 0.1], [0.0, t], base="pinned")


def test_a_pinned_base_off_the_wave_ends_the_link_where_the_wave_enters_its_circle():
    # h = 0.05 − 0.5 u: the wave is 50 mm off a pinned base and passes 44.72 mm from it; a 45 mm
    # link's circle meets it twice downstream, and the link ends at the first (the wave's entry).
    @dataclass(frozen=True)
    class OffsetLine(PolynomialWave):
        def h(self, x, t):
            return 0.05 + super().h(x, t)

    wave = OffsetLine(slope=-0.5)
    chain = discretize(wave, [0.045], [0.0], base="pinned")
    end = chain.points[0, 1]
    assert np.hypot(*(end - chain.points[0, 0])) == pytest.approx(0.045, abs=1e-12)
    assert end[1] == pytest.approx(wave.h(end[0], 0.0), abs=1e-12)
    # The first of the two roots of u² + (0.05 − 0.5u)² = 0.045² downstream.
    u = np.roots([1.25, -0.05, 0.05**2 - 0.045**2])
    assert np.all(u > 0)
    assert end[0] - wave.tail_start_m == pytest.approx(np.min(u), rel=1e-9)


def test_bad_base_mode_names_the_value(trevally_wave):
    with pytest.raises(ValueError, match=r"base must be one of \('pinned', 'follow'\), got 'free'"):
        discretize(trevally_wave, DEFAULT_LINK_LENGTHS_M, [0.0], base="free")


def test_a_user_wave_with_a_non_positive_frequency_is_rejected():
    with pytest.raises(ValueError, match=r"frequency must be > 0 Hz, got 0\.0"):
        discretize(PolynomialWave(frequency_hz=0.0), [0.1], [0.0])


def test_bad_sample_counts_are_rejected(trevally_wave):
    with pytest.raises(ValueError, match=r"samples must be a positive integer, got 0"):
        period_times(trevally_wave, 0)
