"""Deployment files agree with Settings: compose sets every TPVP_* variable and nothing else,
docs/service.md documents each one, and the image installs torch before the project."""

from __future__ import annotations

import re
from pathlib import Path

from tpvp_service.core.config import Settings

ROOT = Path(__file__).resolve().parents[2]
VARIABLES = {f"TPVP_{name.upper()}" for name in Settings.model_fields}


def test_compose_env_matches_settings():
    text = (ROOT / "docker" / "compose.yaml").read_text()
    used = set(re.findall(r"^\s+(TPVP_[A-Z_]+):", text, flags=re.M))
    assert used == VARIABLES, (sorted(used - VARIABLES), sorted(VARIABLES - used))


def test_docs_list_every_variable():
    text = (ROOT / "docs" / "service.md").read_text()
    documented = set(re.findall(r"^\| `(TPVP_[A-Z_]+)` \|", text, flags=re.M))
    assert documented == VARIABLES, (sorted(documented - VARIABLES), sorted(VARIABLES - documented))


def test_dockerfile_installs_torch_first_and_open3d_libs():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert text.index("torch==${TORCH_VERSION}") < text.index("pip install ./clients")
    for lib in ("libgl1", "libegl1", "libgomp1", "libusb-1.0-0"):
        assert lib in text


def test_settings_defaults_are_safe(monkeypatch, tmp_path):
    for var in VARIABLES:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    s = Settings()
    assert s.host == "127.0.0.1" and s.auth is True and s.data_dir == tmp_path / "tpvp"
    assert s.resolved_database_url() == f"sqlite:///{tmp_path / 'tpvp' / 'tpvp.sqlite3'}"
    assert s.link_secret is None and s.page_link_ttl_s == 3600


def test_default_data_dir_follows_xdg_then_home(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("TPVP_DATA_DIR", raising=False)
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    assert Settings().data_dir == tmp_path / "home" / ".local" / "share" / "tpvp"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")  # the XDG spec: relative paths are invalid
    assert Settings().data_dir == tmp_path / "home" / ".local" / "share" / "tpvp"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert Settings().data_dir == tmp_path / "xdg" / "tpvp"
    monkeypatch.setenv("TPVP_DATA_DIR", str(tmp_path / "mine"))
    assert Settings().data_dir == tmp_path / "mine"


def test_server_process_does_not_import_the_heavy_library():
    """torch, open3d and OR-Tools load only in the planning processes (the server stays small)."""
    import subprocess
    import sys

    code = ("import sys, tpvp_service.main, tpvp_service.cli; tpvp_service.main.create_app(); "
            "print(sorted(m for m in ('torch', 'open3d', 'ortools') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
