"""Content fingerprints of point clouds and the tags of a cloud's versions.

One definition for every layer that names a cloud by its content: the service's store and its
``ETag`` headers, and the SDK's in-process backend, so that both give the same tag to the same
upload.
"""

from __future__ import annotations

import hashlib

import numpy as np


def points_sha256(points: np.ndarray) -> str:
    """SHA-256 (hex) of ``points`` as little-endian float64 (N, 3) in C order."""
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()


def version_tag(version: int, sha256: str) -> str:
    """The quoted tag of version ``version`` of a cloud with hash ``sha256``: ``"v3-<16 hex>"``
    (an HTTP strong entity tag)."""
    return f'"v{version}-{sha256[:16]}"'


def tag_matches(tags: str, tag: str) -> bool:
    """Strong comparison of a comma-separated list of tags against ``tag`` (``*`` matches any),
    as RFC 9110 compares an ``If-Match`` header."""
    return any(t == "*" or t == tag for t in (t.strip() for t in tags.split(",")))
