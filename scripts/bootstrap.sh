#!/usr/bin/env bash
# Create or update the project's virtual environment (.venv) and make sure the Debian
# libraries open3d needs are present, and Debian's chromium (the browser the tests open the 3D
# plan pages in, driven by Playwright; no browser is downloaded). Called by `make demo` and
# `make test`; safe to re-run. One line per step; what the installers print goes to
# $VENV/bootstrap.log (its last lines are shown when a step fails).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
VENV="${VENV:-.venv}"
LOG="$VENV/bootstrap.log"
DEBIAN_LIBS="libgl1 libegl1 libgomp1 libusb-1.0-0"
# Only the browser tests need it; without it they skip, saying why.
DEBIAN_TEST_PKGS="chromium"

missing_libs() {
    command -v dpkg-query >/dev/null 2>&1 || return 0
    local lib
    for lib in "$@"; do
        dpkg-query -W -f='${Status}' "$lib" 2>/dev/null | grep -q "install ok installed" || printf '%s ' "$lib"
    done
}

# shellcheck source=scripts/bootstrap_step.sh
. "scripts/bootstrap_step.sh"

# ensure_debian WHAT fatal|optional PKG...: install the missing packages (as root), else say how.
ensure_debian() {
    local what="$1" need="$2" missing
    shift 2
    missing="$(missing_libs "$@")"
    [ -n "$missing" ] || return 0
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        step "installing Debian packages for $what: $missing" \
            sh -c "apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing"
    else
        echo "bootstrap: $what needs these Debian packages, missing here: $missing" >&2
        echo "bootstrap: run: sudo apt-get install -y $missing" >&2
        [ "$need" = optional ] || exit 1
    fi
}

ensure_debian open3d fatal $DEBIAN_LIBS
ensure_debian "the browser tests (they skip without it)" optional $DEBIAN_TEST_PKGS

if [ ! -x "$VENV/bin/python" ]; then
    echo "bootstrap: creating $VENV"
    "$PYTHON" -m venv "$VENV"
fi

stamp="$VENV/.tpvp-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ setup.py -nt "$stamp" ] \
        || [ clients/pyproject.toml -nt "$stamp" ]; then
    step "upgrading pip" "$VENV/bin/python" -m pip install --upgrade pip
    # The CPU build of torch first: the project's range (torch>=2.2,<3) is then satisfied and pip
    # never downloads a multi-GB CUDA build. A user with a GPU installs their own torch first.
    if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
        # TORCH_INDEX_URL (e.g. PyTorch's CPU wheel index) where no local CPU wheel exists.
        step "installing torch 2.13.0 (CPU)" \
            "$VENV/bin/python" -m pip install ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "torch==2.13.0"
    fi
    # The SDK (clients/, distribution tpvp-client) and the project (tpvp: the library, the service
    # as tpvp_service, the scanner client as tpvp_scanner) in one command, so pip takes the local SDK.
    step "installing the project and its test tools (a few minutes the first time)" \
        "$VENV/bin/python" -m pip install -e ./clients -e ".[dev,arm]"
    touch "$stamp"
    echo "bootstrap: ready ($VENV; installer output in $LOG)"
fi
