"""The notebooks under notebooks/ run: each is executed at small sizes and fails on a failing cell.

Each notebook reads ``SATDRAG_NOTEBOOK_SMALL``; set to 1 here, it runs few Monte Carlo members,
the cheaper models where the point does not need the exact one, and skips the slowest
compilations. A copy is executed in a temporary folder with the ``python3`` kernel, which
``jupyter_client`` starts with this interpreter, so the committed notebooks (stored with the
outputs of a full-size run) are never rewritten. Cost: compiling the models, above all the
forward-mode derivative of the fits in notebook 03 (minutes on two cores).

The stored outputs cannot drift from the code: ``test_stored_outputs_match_a_full_run``
executes a notebook at full size and compares its printed text, number by number, with what
is stored. Notebook 04, the cheapest (about 20 s on two cores), runs in the full suite; the
others are marked ``nightly`` and run only when asked for (``-m nightly``; about ten minutes
for all of them on two cores, see ``notebooks/README.md``).
"""

import re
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


#: The notebook whose full-size run is part of the full suite: the cheapest. The others run
#: at full size only in the nightly tier.
FULL_SIZE_IN_SUITE = "04_attitude_resonance"
#: What a fresh run may change in the printed text: run times ("12.5 s"), the age of the
#: space-weather file ("240 days ago"), and absolute paths (the folder of the shared data).
VOLATILE = (re.compile(r"\d+(?:\.\d+)?(?= ?s\b)"), re.compile(r"\d+(?= days ago)"),
            re.compile(r"(?:/[\w.+-]+)+/(?=[\w.+-]+)"))
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def text_outputs(nb) -> list[str]:
    """Each code cell's printed text: its streams and the plain text of its results."""
    out = []
    for cell in (c for c in nb.cells if c.cell_type == "code"):
        parts = []
        for o in cell.outputs:
            if o.output_type == "stream":
                parts.append(o.text)
            elif o.output_type in ("execute_result", "display_data") and "image/png" not in o.data:
                parts.append(o.data.get("text/plain", ""))
        text = "".join(parts)
        for pattern in VOLATILE:
            text = pattern.sub("", text)
        out.append(text)
    return out


def last_place(token: str) -> float:
    """One unit in the last printed digit of a number as printed ("1.25e-06" -> 1e-08)."""
    mantissa, _, exponent = token.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 10.0 ** (int(exponent or 0) - decimals)


def assert_same_text(stored: str, fresh: str, where: str) -> None:
    """The same words, and numbers equal to within one unit in their last printed digit.

    One unit, not zero: a value on a rounding boundary may print either way on another
    machine's floating point; anything larger is a change in what the code computes.
    """
    assert NUMBER.sub("#", stored) == NUMBER.sub("#", fresh), (
        f"{where}: the text differs\n--- stored\n{stored}\n--- fresh\n{fresh}")
    for a, b in zip(NUMBER.findall(stored), NUMBER.findall(fresh)):
        tol = max(last_place(a), last_place(b)) * 1.000001
        assert abs(float(a) - float(b)) <= tol, (
            f"{where}: stored {a}, fresh {b}\n--- stored\n{stored}\n--- fresh\n{fresh}")


def full_size_marks(name):
    marks = [pytest.mark.slow, *SHARED_MARKS.get(name, [])]
    return marks if name == FULL_SIZE_IN_SUITE else [pytest.mark.nightly, *marks]


@pytest.mark.parametrize("name", [pytest.param(n, marks=full_size_marks(n)) for n in NOTEBOOKS])
def test_stored_outputs_match_a_full_run(name, tmp_path, monkeypatch):
    """A full-size run prints what the committed notebook stores (run times aside)."""
    copy = tmp_path / f"{name}.ipynb"
    shutil.copyfile(NOTEBOOK_DIR / f"{name}.ipynb", copy)
    stored = nbformat.read(copy, as_version=4)
    fresh = nbformat.read(copy, as_version=4)
    monkeypatch.delenv("SATDRAG_NOTEBOOK_SMALL", raising=False)  # inherited by the kernel
    monkeypatch.setenv("SATDRAG_SHARED_DATA", str(SHARED_DATA))
    client = nbclient.NotebookClient(fresh, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    finally:
        nbformat.write(fresh, copy)  # the fresh run, for inspection after a failure
    old, new = text_outputs(stored), text_outputs(fresh)
    assert len(old) == len(new)
    for i, (a, b) in enumerate(zip(old, new)):
        assert_same_text(a, b, f"{name}, code cell {i + 1}")
