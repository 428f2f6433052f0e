"""The third-party data the tests read, from the shared folder beside the repository.

The repository keeps no copy of the TLE history or the space-weather file: they live in
``<repo>/../shared/data`` (``$SATDRAG_SHARED_DATA`` names another folder). A test that needs
one is marked with [`needs_kosmos_tle`] or [`needs_space_weather`], which skip it, naming the
missing path, where the folder is absent.
"""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("SATDRAG_SHARED_DATA") or REPO.parent / "shared" / "data")
KOSMOS_TLE = SHARED_DATA / "kosmos482_6073.tle"
SPACE_WEATHER = SHARED_DATA / "SW-All.csv"


def missing_reason(path: Path) -> str:
    return (f"needs {path}, the shared data beside the repository (absent; "
            "SATDRAG_SHARED_DATA names another folder)")


needs_kosmos_tle = pytest.mark.skipif(not KOSMOS_TLE.is_file(), reason=missing_reason(KOSMOS_TLE))
needs_space_weather = pytest.mark.skipif(not SPACE_WEATHER.is_file(),
                                         reason=missing_reason(SPACE_WEATHER))
