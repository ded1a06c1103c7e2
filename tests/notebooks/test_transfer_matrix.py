def test_transfer_matrix_notebook_runs(run_notebook, tmp_path):
    _, text = run_notebook("transfer_matrix.ipynb", timeout=600)
    assert "loaded 4 agents" in text
    assert "no mitigation, 256 shots" in text and "readout mitigation, 256 shots" in text
    assert "mitigated - unmitigated" in text
    assert (tmp_path / "notebook_transfer_matrix.png").stat().st_size > 1000
    assert (tmp_path / "train" / "f50Hz" / "agents" / "seed_3" / "meta.json").exists()
