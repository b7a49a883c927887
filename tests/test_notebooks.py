"""Every notebook runs top to bottom in its short mode (FISHDRAKE_SHORT=1); a cell that
raises fails the suite. Notebooks are committed with their outputs cleared."""

import json
import os
import pathlib
import sys

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = ["01_waves", "02_link_lengths", "03_simulated_tail", "04_thrust_speed_sweeps",
            "05_species_compared", "06_rig", "07_link_study", "08_energy"]


def test_all_notebooks_are_present():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_with_outputs_cleared(path):
    book = json.loads(path.read_text())
    for cell in book["cells"]:
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, f"{path.name}: clear the outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_in_short_mode(path, tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_SHORT", "1")
    monkeypatch.setenv("FISHDRAKE_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernel is this interpreter's (the venv's), whatever kernelspec is first on the path.
    monkeypatch.setenv("PATH", str(pathlib.Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])
    book = nbformat.read(str(path), as_version=4)
    client = nbclient.NotebookClient(book, timeout=240, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError naming the failing cell
