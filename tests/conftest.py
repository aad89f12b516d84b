import json
from pathlib import Path

import numpy as np
import pytest

from columna_gym import ColumnA

DATA = Path(__file__).resolve().parents[1] / "src" / "columna_gym" / "data"
REFERENCE = DATA / "skogestad_column_a_steady_state.json"


@pytest.fixture(scope="session")
def col() -> ColumnA:
    return ColumnA()


@pytest.fixture(scope="session")
def x_ref() -> np.ndarray:
    ss = json.loads(REFERENCE.read_text())["steady_state"]
    return np.r_[ss["compositions"], ss["holdups_kmol"]]
