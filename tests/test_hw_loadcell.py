"""Load-cell stream parsing, tare, calibration from the thesis masses, the emulated
Arduino stream on a pty, and the calibration stored in the rig configuration."""

import math
import time

import numpy as np
import pytest

from fishdrake.hardware import loadcell as lc
from fishdrake.hardware.rig import RigConfig, load_rig, save_rig


def test_parse_line_accepts_only_whole_sample_lines():
    assert lc.parse_line("HX711,-8123\r\n") == -8123
    assert lc.parse_line(b"HX711,8388607\n") == 8388607
    for junk in ("fishdrake-hx711 ready gain=128", "X711,-55", "HX711,", "HX711,12a", "",
                 "HX711,8388608", "\x00\x13 noise", "one reading:\t12.0"):
        assert lc.parse_line(junk) is None, junk


def test_calibration_from_thesis_masses_by_hand():
    # 4 g → 0.0392266 N, 6.5 g → 0.0637432 N; k = 2e5 counts/N, offset 1000 counts
    k, offset = 2.0e5, 1000.0
    masses = [0.0, 4.0, 6.5]
    raw = [offset + k * m * 1e-3 * 9.80665 for m in masses]
    cal = lc.calibrate(masses, raw)
    assert cal.counts_per_newton == pytest.approx(k)
    assert cal.offset_counts == pytest.approx(offset)
    assert cal.residual_n == pytest.approx(0.0, abs=1e-12)
    assert cal.newtons(offset + k * 0.0637432) == pytest.approx(0.0637432)
    # A 10-count error on the 4 g point: the fit residual is nonzero and in newtons.
    raw[1] += 10.0
    noisy = lc.calibrate(masses, raw)
    assert 1e-6 < noisy.residual_n < 10.0 / k


def test_calibration_refuses_bad_input():
    with pytest.raises(ValueError, match="masses .* must differ"):
        lc.calibrate([4.0, 4.0], [1, 2])
    with pytest.raises(ValueError, match="≥ 2"):
        lc.calibrate([4.0], [1])
    with pytest.raises(ValueError, match="not calibrated"):
        lc.LoadCellCalibration(0.0, 0.0).newtons(5)


def test_reader_on_emulated_stream_with_banner_and_garbage():
    force = {"value": 0.0}
    with lc.LoadCellEmulator(lambda: force["value"], offset_counts=5000, counts_per_newton=2e5,
                             rate_hz=50, noise_counts=0) as emu:
        with lc.LoadCellReader(emu.device_path, calibration=None) as reader:
            reader.wait_for_samples(3)
            emu.inject_garbage()
            emu.reset()
            offset = reader.tare(5)
            assert offset == pytest.approx(5000)
            force["value"] = 4e-3 * lc.G
            time.sleep(0.1)
            raw4 = reader.mean_raw(5)
            force["value"] = 6.5e-3 * lc.G
            time.sleep(0.1)
            raw65 = reader.mean_raw(5)
            cal = lc.calibrate([0.0, 4.0, 6.5], [offset, raw4, raw65])
            reader.calibration = cal
            assert cal.counts_per_newton == pytest.approx(2e5, rel=1e-3)
            assert reader.thrust() == pytest.approx(6.5e-3 * lc.G, abs=2e-5)
            assert reader.skipped >= 3 and reader.banners >= 2
            times = np.array([t for t, _ in reader.samples])
            # stamped on arrival: lines that arrive in one read share a stamp
            assert np.all(np.diff(times) >= 0) and times[-1] <= time.monotonic()


def test_calibration_is_stored_in_rig_config(tmp_path):
    rig = RigConfig(port="/dev/ttyUSB0")
    cal = lc.LoadCellCalibration(1234.0, 2.5e5, 1.5e-4, -1.0)
    rig.load_cell = cal.to_config(rig.load_cell)
    path = tmp_path / "rig.yaml"
    save_rig(rig, path)
    loaded = load_rig(path)
    assert lc.LoadCellCalibration.from_config(loaded.load_cell) == cal
    assert loaded.joints[2].p_gain == 3000 and loaded.joints[2].d_gain == 250


def test_reader_refuses_missing_port():
    with pytest.raises(ValueError, match="cannot open load-cell port '/dev/nonexistent-hx711'"):
        lc.LoadCellReader("/dev/nonexistent-hx711").open()
    assert math.isnan(lc.LoadCellReader("x").thrust())
