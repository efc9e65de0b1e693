"""Static files of the pages (no authentication, outside /v1): plotly.js, once per browser.

The path carries plotly's version, so a browser may keep the file for a year
(``Cache-Control: immutable``): a new plotly release is a new path.
"""

from __future__ import annotations

from functools import lru_cache
from importlib.metadata import version

from fastapi import APIRouter, Request, Response

router = APIRouter(prefix="/static", tags=["static"])

PLOTLY_VERSION = version("plotly")

#: ``Cache-Control`` of versioned static files.
IMMUTABLE = "public, max-age=31536000, immutable"


@lru_cache(maxsize=1)
def _plotly_js() -> bytes:
    from plotly.offline import get_plotlyjs

    return get_plotlyjs().encode("utf-8")


@router.get(f"/plotly-{PLOTLY_VERSION}.min.js", include_in_schema=False)
def plotly_js() -> Response:
    """plotly.js of the installed ``plotly`` package, the pages' one script."""
    return Response(_plotly_js(), media_type="text/javascript", headers={"Cache-Control": IMMUTABLE})


def plotly_js_path(request: Request) -> str:
    """The URL path of :func:`plotly_js` on this server (behind any ``root_path``)."""
    return request.url_for("plotly_js").path
