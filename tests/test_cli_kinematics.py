"""``fishdrake waves`` and ``fishdrake optimize-links`` through ``fishdrake.cli.main``."""

import re

import numpy as np
import pytest

from fishdrake.cli import main
from fishdrake.kinematics import discretize, period_times
from fishdrake.report import format_table
from fishdrake.species import get_species


def run(capsys, *argv):
    """(exit code, stdout, stderr) of ``fishdrake argv…``; argparse errors exit 2 too."""
    try:
        code = main(list(argv))
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def test_waves_prints_the_wave_the_fit_next_to_table_5_1_and_s_sum(capsys):
    code, out, err = run(capsys, "waves", "--species", "trevally")
    assert code == 0, err
    assert "carangiform, eq. (4)" in out
    assert "107.52, 77.56, 67.46 mm" in out
    # Table 5.1's trevally drive printed next to the fit.
    for value in ("17.60", "17.00", "39.00", "-23.00", "-35.00", "-30.00"):
        assert value in out
    assert "0.75 Hz" in out
    # S_sum: the number printed is the period mean of eq. (7), in mm².
    wave = get_species("trevally").wave
    expected = discretize(wave, [0.10752, 0.07756, 0.06746], period_times(wave, 200)).mean_s_sum * 1e6
    match = re.search(r"S_sum \(eq\. 7\): mean over the period ([0-9.]+) mm²", out)
    assert match and float(match.group(1)) == pytest.approx(expected, abs=0.006)


def test_waves_for_the_boxfish_fits_only_the_caudal_joint(capsys):
    code, out, _ = run(capsys, "waves", "--species", "boxfish", "--samples", "50")
    assert code == 0
    rows = [line.split() for line in out.splitlines() if re.match(r"\s+[123]\s+\d", line)]
    assert [float(r[2]) for r in rows] == [0.0, 0.0, 20.0]  # fitted amplitudes (°)


def test_waves_takes_link_lengths_in_mm_and_a_pinned_base(capsys):
    code, out, err = run(capsys, "waves", "--species", "butterfish", "--links", "120,70,50", "--base", "pinned")
    assert code == 0, err
    assert "120.00, 70.00, 50.00 mm" in out and "first base: pinned" in out
    code, out, err = run(capsys, "waves", "--species", "trevally", "--links", "100,100")
    assert code == 0, err
    assert "not compared: it has 3 joints, the chain 2" in out


def test_waves_plot_writes_a_png(capsys, tmp_path):
    path = tmp_path / "trevally.png"
    code, out, err = run(capsys, "waves", "--species", "trevally", "--samples", "60", "--plot", str(path))
    assert code == 0, err
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert str(path) in out


def test_optimize_links_prints_lengths_ratios_s_sum_and_the_thesis_values(capsys):
    code, out, err = run(capsys, "optimize-links", "--species", "trevally", "--n-links", "3", "--samples", "16")
    assert code == 0, err
    # Table 3.1 and Table 4.1 values, and their ratios of the total (%).
    for value in ("13.50", "9.72", "8.77", "107.52", "77.56", "67.46", "42.20", "30.38", "27.41",
                  "42.58", "30.71", "26.71"):
        assert value in out, value
    assert "scipy SLSQP" in out and "S_sum mean (mm²)" in out
    rows = [line.split() for line in out.splitlines() if re.match(r"\s+[123]\s+\d+\.\d+\s+\d", line)]
    lengths = np.array([float(r[1]) for r in rows])
    ratios = np.array([float(r[2]) for r in rows])
    assert lengths.size == 3 and lengths.sum() == pytest.approx(252.54, abs=0.02)
    np.testing.assert_allclose(ratios, lengths / lengths.sum() * 100, atol=0.01)
    # Δ columns: ours − thesis in percentage points.
    np.testing.assert_allclose([float(r[5]) for r in rows], ratios - [42.20, 30.38, 27.41], atol=0.011)
    np.testing.assert_allclose([float(r[8]) for r in rows], ratios - [42.58, 30.71, 26.71], atol=0.011)


def test_optimize_links_takes_the_number_of_links_from_n_links(capsys):
    code, out, err = run(capsys, "optimize-links", "--species", "butterfish", "--n-links", "4", "--samples", "8")
    assert code == 0, err
    assert "over 4 link lengths" in out
    rows = [line.split() for line in out.splitlines() if re.match(r"\s+[1-9]\s+\d+\.\d+\s+\d", line)]
    assert [int(r[0]) for r in rows] == [1, 2, 3, 4]
    assert sum(float(r[1]) for r in rows) == pytest.approx(252.54, abs=0.02)
    assert all(float(r[1]) >= 46.5 - 0.01 for r in rows)


def test_optimize_links_study_reports_rows_that_do_not_fit(capsys):
    code, out, err = run(capsys, "optimize-links", "--study", "--species", "boxfish", "--samples", "8")
    assert code == 0, err
    lines = out.splitlines()
    assert sum(bool(re.match(r"boxfish\s+[1-6]\s", line)) for line in lines) == 6
    six = next(line for line in lines if re.match(r"boxfish\s+6\s", line))
    assert "does not fit" in six and not re.search(r"\d+\.\d+", six.split("fit", 1)[1])
    assert "boxfish, N = 6 does not fit: 6 links of at least 46.5 mm need 279.0 mm" in out
    assert "N-link study" in err  # the tqdm progress bar goes to stderr


@pytest.mark.parametrize("argv, message", [
    (["waves", "--species", "tuna"], r"unknown species 'tuna'; choose one of trevally, butterfish, boxfish"),
    (["optimize-links", "--species", "tuna"], r"unknown species 'tuna'"),
    (["waves", "--links", "100,abc"], r"--links: link 2 is 'abc', not a number"),
    (["waves", "--links", "100,-5"], r"--links: link 2 is -5 mm; link lengths must be finite and > 0 mm"),
    (["waves", "--links", "nan"], r"--links: link 1 is nan mm"),
    (["waves", "--links", "200,100"], r"the links total 300\.00 mm but only 252\.54 mm of body"),
    (["waves", "--base", "free"], r"--base must be one of pinned, follow, got 'free'"),
    (["waves", "--samples", "1"], r"--samples must be at least 2"),
    (["optimize-links", "--n-links", "0"], r"--n-links must be a number of links ≥ 1, got 0"),
    (["optimize-links", "--n-links", "6"], r"6 links of at least 46\.5 mm need 279\.0 mm"),
    # --links means link lengths in mm in every command; a count goes in --n-links.
    (["optimize-links", "--links", "3"], r"^fishdrake optimize-links: error: --links 3: --links takes link "
                                         r"lengths in mm .*--n-links"),
    (["optimize-links", "--study", "--links", "100,80,70"], r"--links 100,80,70: .*--n-links"),
    (["optimize-links", "--study", "--n-links", "4"], r"--n-links 4 does not apply with --study, which runs N = 1…6"),
    (["optimize-links", "--min-link", "-1"], r"--min-link must be a finite length ≥ 0 mm, got -1\.0"),
])
def test_bad_input_exits_2_with_a_message(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert re.search(message, err), err
    assert err.startswith(f"fishdrake {argv[0]}: error:")
    assert len(err.strip().splitlines()) == 1 and out == ""  # one line, before any work


def test_format_table_aligns_numbers_right_and_text_left():
    text = format_table(["name", "value"], [["a", 1.5], ["long name", -0.001], ["c", None]])
    assert text.splitlines() == [
        "name       value",
        "---------  -----",
        "a           1.50",
        "long name   0.00",
        "c              —",
    ]
    with pytest.raises(ValueError, match=r"row 0 has 3 cells for 2 columns"):
        format_table(["a", "b"], [[1, 2, 3]])


def test_waves_plot_makes_its_folder_before_any_work(tmp_path, capsys):
    from fishdrake.cli import main

    target = tmp_path / "nodir" / "sub" / "w.png"
    assert main(["waves", "--plot", str(target)]) == 0
    assert target.stat().st_size > 0 and f"figure written to {target}" in capsys.readouterr().out
