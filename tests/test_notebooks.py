"""The notebooks under notebooks/ run: each is executed at small sizes and fails on a failing cell.

Each notebook reads ``SATDRAG_NOTEBOOK_SMALL``; set to 1 here, it runs few Monte Carlo members,
the cheaper models where the point does not need the exact one, and skips the slowest
compilations. A copy is executed in a temporary folder with the ``python3`` kernel, which
``jupyter_client`` starts with this interpreter, so the committed notebooks (stored with the
outputs of a full-size run) are never rewritten. Cost: compiling the models, above all the
forward-mode derivative of the fits in notebook 03 (minutes on two cores).
"""

import shutil
from pathlib import Path

import pytest
from _shared_data import SHARED_DATA, needs_kosmos_tle, needs_space_weather

nbformat = pytest.importorskip("nbformat", reason="nbformat is needed to read the notebooks")
nbclient = pytest.importorskip("nbclient", reason="nbclient is needed to execute the notebooks")
pytest.importorskip("ipykernel", reason="ipykernel is needed for the python3 kernel")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = (
    "01_reproduce_the_paper",
    "02_monte_carlo_lifetime",
    "03_fit_scale_height",
    "04_attitude_resonance",
    "05_real_atmosphere",
    "06_your_own_satellite",
)
#: Seconds a single cell may take: the longest is the first fit of notebook 03, which compiles
#: the Levenberg-Marquardt solver with the laplace model's forward-mode Jacobian.
CELL_TIMEOUT_S = 1200


def test_every_notebook_is_listed():
    assert sorted(p.stem for p in NOTEBOOK_DIR.glob("*.ipynb")) == sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_has_outputs_and_no_errors(name):
    """Stored executed at full size, top to bottom, without an error: it reads well unrun."""
    nb = nbformat.read(NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    for c in code:
        assert all(o.output_type != "error" for o in c.outputs), c.source[:80]
    assert any(o.get("data", {}).get("image/png") for c in code for o in c.outputs)
    # The first cell says which sizes ran: the committed outputs must be the full ones.
    first = "".join(o.get("text", "") for o in code[0].outputs if o.output_type == "stream")
    assert first.startswith("sizes: full"), first


#: The notebooks that read the shared data (the Kosmos 482 TLEs; 05 and 06 the space weather).
SHARED_MARKS = {"03_fit_scale_height": [needs_kosmos_tle],
                "05_real_atmosphere": [needs_kosmos_tle, needs_space_weather, pytest.mark.slow],
                "06_your_own_satellite": [needs_space_weather, pytest.mark.slow]}


@pytest.mark.parametrize("name", [pytest.param(n, marks=SHARED_MARKS.get(n, [])) for n in NOTEBOOKS])
def test_notebook_executes(name, tmp_path, monkeypatch):
    copy = tmp_path / f"{name}.ipynb"
    shutil.copyfile(NOTEBOOK_DIR / f"{name}.ipynb", copy)
    nb = nbformat.read(copy, as_version=4)
    monkeypatch.setenv("SATDRAG_NOTEBOOK_SMALL", "1")  # inherited by the kernel
    monkeypatch.setenv("SATDRAG_SHARED_DATA", str(SHARED_DATA))  # the copy runs elsewhere
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()  # raises CellExecutionError, naming the cell, when one fails
    finally:
        nbformat.write(nb, copy)  # the executed copy, for inspection after a failure
