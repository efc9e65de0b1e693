"""The clients layer's own programs, installed as ``tpvp_scanner``: the simulated scanner
(:mod:`tpvp_scanner.simulate`), the ``tpvp simulate`` / ``tpvp demo`` commands
(:mod:`tpvp_scanner.cli`) and the test-server helper (:mod:`tpvp_scanner.server`). They talk to
the service through the SDK, ``tpvp_client`` (``clients/tpvp_client/``, a distribution of its own).
"""
