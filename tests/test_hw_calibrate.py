"""``fishdrake calibrate-load-cell`` against the emulated HX711 stream on a pty: the fit
recovers the emulator's own offset and counts per newton, the rig file gets them (its
comments kept, the old file backed up), and saturated, noisy or non-increasing readings
are refused with the rig file untouched."""

import pathlib

import pytest

from fishdrake import cli
from fishdrake.hardware import loadcell as lc
from fishdrake.hardware.calibrate import CalibrationRefused, run_calibration
from fishdrake.hardware.rig import load_rig

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture
def rig_with_cell(tmp_path):
    """The shipped rig file, its load cell pointed at an emulator started by the test."""
    def make(emulator):
        text = (REPO / "hw" / "rig.yaml").read_text().replace("/dev/ttyACM0", emulator.device_path)
        path = tmp_path / "rig.yaml"
        path.write_text(text)
        return path
    return make


class Operator:
    """Answers the prompts: puts on the mass each one asks for (the emulator's force)."""

    def __init__(self, force, masses_g, scale=1.0):
        self.force, self.masses, self.scale, self.prompts = force, list(masses_g), scale, []

    def __call__(self, text):
        self.prompts.append(text)
        mass = 0.0 if len(self.prompts) == 1 else self.masses[len(self.prompts) - 2]
        self.force["N"] = self.scale * mass * 1e-3 * lc.G


def test_calibration_recovers_the_cell_and_writes_the_rig_file(rig_with_cell):
    force = {"N": 0.0}
    with lc.LoadCellEmulator(lambda: force["N"], offset_counts=-12345.0, counts_per_newton=2.2e5,
                             noise_counts=20.0, rate_hz=50.0) as emulator:
        path = rig_with_cell(emulator)
        before = path.read_text()
        operator = Operator(force, [4.0, 6.5])
        calibration, points, backup = run_calibration(path, prompt=operator, say=lambda text: None)
    assert len(operator.prompts) == 3 and "Remove every mass" in operator.prompts[0]
    assert "4 g" in operator.prompts[1] and "6.5 g" in operator.prompts[2]
    # The emulator's own constants, within the noise of 20 averaged samples per point.
    assert calibration.counts_per_newton == pytest.approx(2.2e5, rel=0.01)
    assert calibration.offset_counts == pytest.approx(-12345.0, abs=30.0)
    assert [q.mass_g for q in points] == [0.0, 4.0, 6.5]
    assert all(q.samples == 20 and 5.0 < q.spread_counts < 60.0 for q in points)
    assert calibration.residual_n < 1e-4
    # Written, validated, comments kept, the old file backed up unchanged.
    loaded = load_rig(path).load_cell
    assert (loaded.offset_counts, loaded.counts_per_newton, loaded.residual_n) == (
        calibration.offset_counts, calibration.counts_per_newton, calibration.residual_n)
    text = path.read_text()
    assert "# tare [counts]; set by calibration" in text and "# Arduino Uno (*)" in text
    assert pathlib.Path(backup).read_text() == before
    assert len(text.splitlines()) == len(before.splitlines())


@pytest.mark.parametrize("case,emulator_args,scale,pattern", [
    ("saturated", dict(offset_counts=lc.RAW_MAX - 2000.0, counts_per_newton=2.2e5), 1.0,
     r"the 4 g reading is saturated: \d+ of 20 samples at the HX711's limits"),
    ("noisy", dict(noise_counts=3000.0), 1.0, r"reading is too noisy: spread \d+ counts over 20 samples, "
                                               r"above the allowed 500"),
    ("wrong way round", dict(counts_per_newton=-2.2e5), 1.0, r"the reading does not increase with the mass"),
    # pure noise at every point: whichever neighbouring pair fails first is named
    ("mass not on the cell", dict(), 0.0, r"the reading does not increase with the mass: (0|4) g gave"),
])
def test_bad_readings_are_refused_and_the_rig_file_kept(rig_with_cell, case, emulator_args, scale, pattern):
    force = {"N": 0.0}
    with lc.LoadCellEmulator(lambda: force["N"], rate_hz=50.0, **emulator_args) as emulator:
        path = rig_with_cell(emulator)
        before = path.read_text()
        with pytest.raises(CalibrationRefused, match=pattern):
            run_calibration(path, prompt=Operator(force, [4.0, 6.5], scale), say=lambda text: None)
    assert path.read_text() == before
    assert list(path.parent.glob("*.bak")) == []


def test_command_line(rig_with_cell, capsys, monkeypatch):
    force = {"N": 0.0}
    with lc.LoadCellEmulator(lambda: force["N"], rate_hz=50.0) as emulator:
        path = rig_with_cell(emulator)
        monkeypatch.setattr("builtins.input", Operator(force, [5.0, 10.0]))
        assert cli.main(["calibrate-load-cell", "--rig", str(path), "--masses", "5,10", "--samples", "10"]) == 0
    out = capsys.readouterr().out
    assert "counts per newton:" in out and "the previous file is kept as" in out
    assert load_rig(path).load_cell.counts_per_newton == pytest.approx(2.2e5, rel=0.02)
    assert cli.main(["calibrate-load-cell", "--rig", str(path), "--masses", "5,heavy"]) == 2
    assert "--masses '5,heavy': give masses in g" in capsys.readouterr().err
