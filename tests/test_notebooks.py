"""The tutorial notebooks run top to bottom in a real kernel, at the tiny scale."""

from __future__ import annotations

import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_the_five_tutorials_are_there():
    assert [path.name for path in NOTEBOOKS] == [
        "01_quickstart.ipynb", "02_boundary_states.ipynb", "03_rl_zoo.ipynb", "04_sb3_bridge.ipynb",
        "05_discrete.ipynb",
    ]  # fmt: skip


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_committed_without_outputs(path):
    notebook = nbformat.read(path, as_version=4)
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name} was committed with outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_executes(path, minari_root, tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_BCQL_SCALE", "tiny")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    notebook = nbformat.read(path, as_version=4)
    client = NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and its traceback, if any cell fails
    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    text = "".join(output.get("text", "") for output in outputs if output.output_type == "stream")
    assert "tiny" in text  # the scale knob was read
    if path.stem == "01_quickstart":
        assert "CQL: normalized score" in text and "BCQL: normalized score" in text
        assert (tmp_path / "runs" / "quickstart_nb" / "bcql.zip").is_file()
    if path.stem == "02_boundary_states":
        assert "beta_G = 2.0: mean entropy on data" in text
        assert any("image/png" in output.get("data", {}) for output in outputs)  # the figures were drawn
    if path.stem == "03_rl_zoo":
        assert "final normalised score" in text and "best normalised score" in text
        assert len(list((tmp_path / "logs_nb_tiny").glob("*/InvertedPendulum-v5_*/evaluations.npz"))) == 2
    if path.stem == "04_sb3_bridge":
        assert "SAC.load's actions differ from CQL's by at most" in text and "the exported SAC's return" in text
        gap = float(text.split("differ from CQL's by at most ")[1].split()[0])
        assert gap < 1e-4
        assert (tmp_path / "logs" / "sac" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()
    if path.stem == "05_discrete":
        assert "DiscreteBC: normalized score" in text and "DiscreteCQL: normalized score" in text
        agree = float(text.split("greedy actions agree with DiscreteCQL's on ")[1].split("%")[0])
        assert agree == 100.0
        assert "online steps: normalized score" in text
        assert (tmp_path / "logs" / "dqn" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()
