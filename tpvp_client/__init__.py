"""``tpvp_client``: the TPVP Python SDK under its public name.

The code lives in :mod:`clients.sdk`; this package re-exports it so robot code writes
``from tpvp_client import Client``. See that module for the documentation.
"""

from clients.sdk import *  # noqa: F401,F403
from clients.sdk import __all__  # noqa: F401
from clients.sdk import errors, files, models, poses  # noqa: F401
