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


def _live_pids_with(marker: str) -> list[int]:
    """Pids of live (not zombie) processes whose command line or environment contains ``marker``."""
    needle = marker.encode()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                if f.read().rsplit(b")", 1)[1].split()[0] == b"Z":
                    continue
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read()
            with open(f"/proc/{entry}/environ", "rb") as f:
                environ = f.read()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if needle in cmdline or needle in environ:
            found.append(int(entry))
    return found


@pytest.fixture(scope="session")
def live_pids_with():
    """``find(marker)``: the live processes that name ``marker`` (a unique data directory, a port)
    in their command line or environment; a test asserts none is left behind."""
    if not os.path.isdir("/proc/self"):
        pytest.skip("no /proc process table on this platform")
    return _live_pids_with
