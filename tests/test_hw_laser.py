"""Laser tip-displacement CSV import with the linear volts → millimetres map."""

import numpy as np
import pytest

from fishdrake.hardware.laser import LaserMap, load_tip_displacement_csv


def test_tektronix_style_csv_with_metadata(tmp_path):
    path = tmp_path / "tek0000.csv"
    path.write_text(
        "Record Length,2500,,0.000,2.0\n"
        "Sample Interval,0.01,,0.010,4.0\n"
        "Trigger Point,0,,0.020,6.0\n"
        ",,,0.030,4.0\n"
        "garbage line\n")
    times, d = load_tip_displacement_csv(path, LaserMap(0.0, 10.0, 30.0, 130.0), centre=False)
    np.testing.assert_allclose(times, [0.0, 0.01, 0.02, 0.03])
    # 2 V → 30 + 0.2·100 = 50 mm; 4 V → 70 mm; 6 V → 90 mm
    np.testing.assert_allclose(d, [0.050, 0.070, 0.090, 0.070])
    _, centred = load_tip_displacement_csv(path, LaserMap(0.0, 10.0, 30.0, 130.0))
    assert centred.mean() == pytest.approx(0.0)


def test_explicit_columns_and_bad_input(tmp_path):
    path = tmp_path / "laser.csv"
    path.write_text("t,v\n0,1\n0.1,2\n")
    times, d = load_tip_displacement_csv(path, LaserMap(1.0, 2.0, 0.0, 5.0), 0, 1, centre=False)
    np.testing.assert_allclose(d, [0.0, 0.005])
    with pytest.raises(ValueError, match="two different voltages"):
        LaserMap(1.0, 1.0)
    path.write_text("t,v\n0.1,1\n0.0,2\n")
    with pytest.raises(ValueError, match="not strictly increasing"):
        load_tip_displacement_csv(path)
