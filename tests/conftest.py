import os

import pytest

# Tests must not depend on more threads than CI's two cores.
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture(scope="session")
def shared_plants():
    from tpvp.data.series import shared_plants_dir

    path = shared_plants_dir()
    if path is None:
        pytest.skip("the shared plant data (../shared/data/plants) is not present")
    return path
