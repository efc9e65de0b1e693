import atexit
import os
import shutil
import tempfile

import pytest

# Tests must not depend on more threads than CI's two cores.
os.environ.setdefault("OMP_NUM_THREADS", "2")

# The service's default data directory is $XDG_DATA_HOME/tpvp: a test (or a server it starts)
# that sets no TPVP_DATA_DIR writes into this temporary directory, never into the real home.
os.environ["XDG_DATA_HOME"] = tempfile.mkdtemp(prefix="tpvp-tests-xdg-")
atexit.register(shutil.rmtree, os.environ["XDG_DATA_HOME"], ignore_errors=True)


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


def _left_behind(marker: str, settle_s: float = 10.0) -> list[int]:
    """The processes naming ``marker`` still alive after up to ``settle_s`` seconds (helpers such as
    multiprocessing's resource tracker exit a moment after the process they serve)."""
    import time

    deadline = time.monotonic() + settle_s
    while (alive := _live_pids_with(marker)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return alive


@pytest.fixture(scope="session")
def live_pids_with():
    """``find(marker)``: the processes that name ``marker`` (a unique data directory, a port) in
    their command line or environment and are still alive after a short settling time; a test
    asserts none is left behind."""
    if not os.path.isdir("/proc/self"):
        pytest.skip("no /proc process table on this platform")
    return _left_behind
