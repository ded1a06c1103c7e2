def test_ensemble_notebook_runs(run_notebook, tmp_path):
    _, text = run_notebook("ensemble.ipynb", timeout=600)
    assert "hybrid_exact" in text and "solve episodes" in text
    assert "mean steps survived" in text
    assert (tmp_path / "notebook_learning_curves.png").stat().st_size > 1000
    assert (tmp_path / "hybrid_exact" / "agents" / "seed_0" / "config.json").exists()
