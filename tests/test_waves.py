"""Body waves (eq. 1–6) and the harmonic drive (eq. 3): derivatives, shapes, bad input."""

import numpy as np
import pytest

from fishdrake.species import SPECIES_NAMES, Species, get_species
from fishdrake.waves import (AnguilliformWave, BcfWave, CarangiformWave, HarmonicDrive,
                             OstraciiformWave)

WAVES = {
    "carangiform": CarangiformWave(),
    "carangiform k=0.7, 1.3 Hz": CarangiformWave(wave_number=0.7, frequency_hz=1.3),
    "anguilliform": AnguilliformWave(),
    "anguilliform l_b=0.2 m": AnguilliformWave(biological_length_m=0.2, frequency_hz=0.8),
    "ostraciiform": OstraciiformWave(),
    "ostraciiform φ=0.4": OstraciiformWave(phase_rad=0.4, amplitude_rad=0.6),
    "bcf s=-1": BcfWave(),
    "bcf s=+1": BcfWave(direction=1, c1=0.1, c2=-0.2, wave_number_per_m=9.0),
}


def _sample_points(wave, rng, count=400):
    x = rng.uniform(min(0.0, wave.tail_start_m), wave.domain_end_m, count)
    if isinstance(wave, OstraciiformWave):
        # h has a kink at the peduncle: keep the central differences on one side of it.
        x = x[np.abs(x - wave.peduncle_m) > 1e-4]
    t = rng.uniform(-2.0, 5.0, x.size)
    return x, t


@pytest.mark.parametrize("name", WAVES)
def test_analytic_derivatives_match_central_differences(name):
    wave = WAVES[name]
    x, t = _sample_points(wave, np.random.default_rng(1))
    eps_t, eps_x = 1e-6, 1e-7
    fd_t = (wave.h(x, t + eps_t) - wave.h(x, t - eps_t)) / (2 * eps_t)
    fd_x = (wave.h(x + eps_x, t) - wave.h(x - eps_x, t)) / (2 * eps_x)
    scale_t = np.max(np.abs(fd_t)) + 1e-12
    scale_x = np.max(np.abs(fd_x)) + 1e-12
    np.testing.assert_allclose(wave.dh_dt(x, t), fd_t, rtol=1e-6, atol=1e-7 * scale_t)
    np.testing.assert_allclose(wave.dh_dx(x, t), fd_x, rtol=1e-6, atol=1e-7 * scale_x)


@pytest.mark.parametrize("name", WAVES)
def test_waves_broadcast_over_x_and_t(name):
    wave = WAVES[name]
    x = np.linspace(wave.tail_start_m, wave.domain_end_m, 7)
    t = np.linspace(0.0, wave.period_s, 5)
    for f in (wave.h, wave.dh_dt, wave.dh_dx):
        table = f(x[None, :], t[:, None])
        assert table.shape == (5, 7)
        np.testing.assert_array_equal(table[3], f(x, t[3]))


@pytest.mark.parametrize("name", WAVES)
def test_waves_are_periodic(name):
    wave = WAVES[name]
    x = np.linspace(wave.tail_start_m, wave.domain_end_m, 50)
    np.testing.assert_allclose(wave.h(x, 0.3 + wave.period_s), wave.h(x, 0.3), atol=1e-12)


def test_carangiform_envelope_is_eq4_in_body_lengths():
    wave = CarangiformWave(body_length_m=0.4)
    # At the head and the tip, |h| reaches c0·l and (c0 + c1 + c2)·l.
    t = np.linspace(0, wave.period_s, 2001)
    assert np.max(np.abs(wave.h(0.0, t))) == pytest.approx(0.02 * 0.4, rel=1e-6)
    assert np.max(np.abs(wave.h(0.4, t))) == pytest.approx(0.1 * 0.4, rel=1e-6)


def test_anguilliform_mapping_keeps_the_biological_shape():
    wave = AnguilliformWave(body_length_m=0.5, biological_length_m=0.1, frequency_hz=0.5)
    scale = 0.5 / 0.1
    # h(x, t) = (l/l_b)·h_b(x l_b/l, t f/f_b), h_b from eq. (5) with the thesis's constants.
    x_b, t_b = 0.07, 0.3

    def h_bio(x, t):
        return 1.7e-3 * np.exp(21.5 * x) * np.sin(2 * np.pi / 0.096 * (x - 0.192 * t))

    assert wave.h(x_b * scale, t_b * 2.0 / 0.5) == pytest.approx(scale * h_bio(x_b, t_b), rel=1e-12)
    assert wave.biological_frequency_hz == pytest.approx(2.0)


def test_ostraciiform_wave_is_a_rigid_body_with_a_rotating_caudal_segment():
    wave = OstraciiformWave(peduncle_m=0.4, amplitude_rad=0.3, frequency_hz=0.55)
    t = np.linspace(0, 2, 31)
    np.testing.assert_array_equal(wave.h(0.39, t), 0.0)
    np.testing.assert_allclose(wave.h(0.45, t), 0.05 * np.tan(0.3 * np.sin(2 * np.pi * 0.55 * t)), atol=1e-15)


def test_bcf_sample_times_are_eq2_instants():
    wave = BcfWave(frequency_hz=0.5)
    np.testing.assert_allclose(wave.sample_times(4), [0.0, 0.5, 1.0, 1.5])


def test_harmonic_drive_velocities_and_accelerations_match_finite_differences():
    drive = HarmonicDrive.from_degrees([17.6, 17.0, 39.0], [-23.0, -35.0, -30.0], [0.75, 0.9, 1.1],
                                       offsets_deg=[1.0, -2.0, 0.5])
    t = np.random.default_rng(3).uniform(-1, 4, 200)
    eps = 1e-6
    fd_v = (drive.positions(t + eps) - drive.positions(t - eps)) / (2 * eps)
    fd_a = (drive.velocities(t + eps) - drive.velocities(t - eps)) / (2 * eps)
    np.testing.assert_allclose(drive.velocities(t), fd_v, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(drive.accelerations(t), fd_a, rtol=1e-6, atol=1e-6)
    assert drive.positions(t).shape == (200, 3)
    assert drive.positions(0.2).shape == (3,)


def test_harmonic_drive_is_eq3():
    drive = HarmonicDrive([0.2, 0.3], [0.1, -0.4], 0.5, offsets_rad=[0.05, 0.0])
    t = 0.37
    np.testing.assert_allclose(drive.positions(t),
                               [0.05 + 0.2 * np.sin(np.pi * t + 0.1), 0.3 * np.sin(np.pi * t - 0.4)])


def test_species_presets_hold_table_5_1():
    table = {  # amplitudes (deg), phases (deg), f (Hz), mean thrust (mN), speed (cm/s)
        "boxfish": ([0, 0, 20], [0, 0, 0], 0.55, 6.46, 10.2),
        "butterfish": ([20, 30, 35], [-44, -44, -35], 0.5, 19.81, 20.7),
        "trevally": ([17.6, 17, 39], [-23, -35, -30], 0.75, 29.8, 25.2),
    }
    assert set(SPECIES_NAMES) == set(table)
    for name, (amplitudes, phases, f, thrust, speed) in table.items():
        species = get_species(name)
        np.testing.assert_allclose(np.rad2deg(species.drive.amplitudes_rad), amplitudes)
        np.testing.assert_allclose(np.rad2deg(species.drive.phases_rad), phases)
        np.testing.assert_allclose(species.drive.frequency_hz, f)
        assert species.wave.frequency_hz == f
        assert species.reference.mean_thrust_mN == thrust
        assert species.reference.forward_speed_cm_s == speed
        assert "Table 5.1" in species.source


def test_ostraciiform_drive_moves_only_the_caudal_joint():
    drive = get_species("boxfish").drive
    t = np.linspace(0, 2 * drive.period_s, 400)
    q, qd = drive.positions(t), drive.velocities(t)
    np.testing.assert_array_equal(q[:, :2], 0.0)
    np.testing.assert_array_equal(qd[:, :2], 0.0)
    assert np.ptp(q[:, 2]) == pytest.approx(2 * np.deg2rad(20.0), rel=1e-3)


def test_a_user_species_is_built_from_the_same_pieces():
    species = Species("mackerel", "Scomber scombrus", "carangiform",
                      wave=CarangiformWave(wave_number=0.95, frequency_hz=1.0),
                      drive=HarmonicDrive.from_degrees([10, 15, 30], [0, -40, -80], 1.0))
    assert species.num_joints == 3


# ------------------------------------------------------------------ bad input


def test_unknown_species_names_the_value():
    with pytest.raises(ValueError, match=r"unknown species 'tuna'.*trevally"):
        get_species("tuna")


@pytest.mark.parametrize("frequency", [0.0, -0.5, np.nan, np.inf])
@pytest.mark.parametrize("cls", [CarangiformWave, AnguilliformWave, OstraciiformWave, BcfWave])
def test_waves_reject_a_non_positive_frequency(cls, frequency):
    with pytest.raises(ValueError, match=r"frequency_hz must be a finite number > 0, got"):
        cls(frequency_hz=frequency)


@pytest.mark.parametrize("frequency, message", [
    (0.0, r"frequency_hz of joint 1 is 0\.0; it must be > 0 Hz"),
    ((1.0, -2.0), r"frequency_hz of joint 2 is -2\.0"),
    (np.nan, r"frequency_hz\[0\] = nan is not finite"),
])
def test_harmonic_drive_rejects_a_bad_frequency(frequency, message):
    with pytest.raises(ValueError, match=message):
        HarmonicDrive([0.1, 0.2], [0.0, 0.0], frequency)


def test_harmonic_drive_rejects_mismatched_and_non_finite_values():
    with pytest.raises(ValueError, match=r"one value per joint"):
        HarmonicDrive([0.1, 0.2], [0.0], 1.0)
    with pytest.raises(ValueError, match=r"amplitudes_rad\[1\] = nan"):
        HarmonicDrive([0.1, np.nan], [0.0, 0.0], 1.0)


def test_wave_parameters_are_checked():
    with pytest.raises(ValueError, match=r"body_length_m must be a finite number > 0, got -1"):
        CarangiformWave(body_length_m=-1)
    with pytest.raises(ValueError, match=r"peduncle_m = 0\.1 must lie on the tail"):
        OstraciiformWave(peduncle_m=0.1)
    with pytest.raises(ValueError, match=r"direction must be \+1 or −1, got 0"):
        BcfWave(direction=0)
