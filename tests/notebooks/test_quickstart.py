def test_quickstart_notebook_runs(run_notebook):
    nb, text = run_notebook("quickstart.ipynb", timeout=300)
    assert "best theta" in text and "parameter shift" in text
    # the teaching cells: every code cell is introduced by a markdown cell
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= kinds.count("code")
