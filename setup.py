"""The package list of the ``tpvp`` distribution (everything else is in pyproject.toml).

The service and the scanner client keep their folders (``service/``, ``clients/``) but install
under non-generic names, ``tpvp_service`` and ``tpvp_scanner``; pyproject.toml cannot combine
package discovery with renamed folders, so the list is built here.
"""

from setuptools import find_packages, setup


def _renamed(name: str, folder: str, *, exclude: tuple[str, ...] = ()) -> list[str]:
    return [name] + [f"{name}.{sub}" for sub in find_packages(folder, exclude=exclude)]


setup(
    packages=find_packages(include=["tpvp", "tpvp.*"])
    + _renamed("tpvp_service", "service")
    # clients/tpvp_client/ is the SDK's own distribution (clients/pyproject.toml)
    + _renamed("tpvp_scanner", "clients", exclude=("tpvp_client", "tpvp_client.*")),
    package_dir={"tpvp_service": "service", "tpvp_scanner": "clients"},
)
