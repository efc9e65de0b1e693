"""``tpvp keys``, ``tpvp serve --no-auth`` refusal and loopback behaviour, ``tpvp openapi``,
``tpvp migrate`` and ``tpvp gc``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import httpx

from service_testlib import ROOT, start_server, stop_server
from tpvp_service.storage.schema import SCHEMA_VERSION


def tpvp(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tpvp_service", *args], env={**os.environ, **env}, cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_keys_create_list_revoke(tmp_path):
    env = {"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": ""}
    created = tpvp("keys", "create", "--tenant", "greenhouse-7", "--name", "robot 1", env=env)
    assert created.returncode == 0, created.stderr
    fields = dict(line.split(":", 1) for line in created.stdout.strip().splitlines())
    key_id, secret = fields["id"].strip(), fields["key"].strip()
    listed = json.loads(tpvp("keys", "list", "--json", env=env).stdout)
    assert [(k["id"], k["tenant"], k["revoked_at"]) for k in listed] == [(key_id, "greenhouse-7", None)]
    assert secret not in json.dumps(listed)  # only the prefix is shown
    db = (tmp_path / "tpvp.sqlite3").read_bytes()
    assert secret.encode() not in db  # only the hash is stored
    assert tpvp("keys", "revoke", key_id, env=env).returncode == 0
    assert tpvp("keys", "revoke", key_id, env=env).returncode == 1
    assert json.loads(tpvp("keys", "list", "--json", env=env).stdout)[0]["revoked_at"] is not None
    bad = tpvp("keys", "create", "--tenant", "bad tenant!", env=env)
    assert bad.returncode == 2 and "tenant" in bad.stderr


def test_no_auth_refused_off_loopback(tmp_path):
    r = tpvp("serve", "--no-auth", "--host", "0.0.0.0", "--port", "1", env={"TPVP_DATA_DIR": str(tmp_path)})
    assert r.returncode == 2 and "non-loopback" in r.stderr


def test_no_auth_on_loopback_serves_without_key(tmp_path):
    proc, url = start_server({"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": "", "TPVP_WARM_WORKERS": "false"},
                             args=("--no-auth",))
    try:
        r = httpx.get(url + "/v1/plants", timeout=10)
    finally:
        stop_server(proc)
    assert r.status_code == 200 and r.json() == {"data": [], "count": 0}


def test_openapi_command_writes_file(tmp_path):
    out = tmp_path / "api.json"
    r = tpvp("openapi", "--output", str(out), env={})
    assert r.returncode == 0
    assert json.loads(out.read_text())["info"]["title"] == "TPVP planning service"


def test_register_adds_the_service_commands():
    import argparse

    from tpvp_service.cli import register

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    register(sub)
    assert set(sub.choices) == {"serve", "keys", "migrate", "retention", "gc", "openapi", "service-bench",
                                "capacity-bench"}
    args = parser.parse_args(["serve", "--host", "127.0.0.1", "--port", "9", "--workers", "2", "--no-auth"])
    assert (args.host, args.port, args.workers, args.no_auth) == ("127.0.0.1", 9, 2, True) and callable(args.func)
    assert parser.parse_args(["keys", "revoke", "key_x"]).key_id == "key_x"


def test_migrate_and_gc_commands(tmp_path):
    from test_migration import make_v1_store

    env = {"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": ""}
    make_v1_store(f"sqlite:///{tmp_path / 'tpvp.sqlite3'}")
    r = tpvp("migrate", env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [
        f"schema version 1 -> {SCHEMA_VERSION}",
        f"moved to the blob store, each verified by SHA-256: 2 prior versions, 1 registrations "
        f"({sum(p.stat().st_size for p in (tmp_path / 'blobs').rglob('*') if p.is_file())} bytes)"]
    orphan = tmp_path / "blobs" / ("a" * 32) / ("b" * 64)
    orphan.parent.mkdir()
    orphan.write_bytes(b"a blob no row refers to")
    os.utime(orphan, (0, 0))  # written long ago
    r = tpvp("gc", "--dry-run", env=env)
    assert r.returncode == 0 and "would delete 1 unreferenced (23 bytes)" in r.stdout and orphan.exists()
    r = tpvp("gc", env={**env, "TPVP_KEEP_PRIOR_VERSIONS": "1"})  # version 1 goes, and its blob at once
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ("pruned 1 prior versions and 0 registrations; 3 blobs, 2 referenced; "
                                "deleted 1 unreferenced (23 bytes)")
    assert not orphan.exists() and len([p for p in (tmp_path / "blobs").rglob("*") if p.is_file()]) == 2


def test_retention_per_tenant(tmp_path):
    env = {"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": "", "TPVP_KEEP_REGISTRATIONS": "10"}
    r = tpvp("retention", "set", "--tenant", "gh-1", "--keep-prior-versions", "3", "--prior-max-age-days", "30", env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ("gh-1 (own): prior versions: 3, at most 30 days old; registrations: 10, no age limit; "
                                "plans: 20")
    r = tpvp("retention", "show", env=env)
    assert r.stdout.splitlines() == [
        "default: prior versions: all, no age limit; registrations: 10, no age limit; plans: 20",
        "gh-1: prior versions: 3, at most 30 days old; registrations: 10, no age limit; plans: 20"]
    assert tpvp("retention", "show", "--tenant", "gh-2", env=env).stdout.startswith("gh-2 (default): prior versions: all")
    r = tpvp("retention", "set", "--tenant", "gh-1", "--keep-plans", "-1", env=env)
    assert r.returncode == 2 and "--keep-plans must be >= 0" in r.stderr
    assert tpvp("retention", "reset", "--tenant", "gh-1", env=env).returncode == 0
    assert tpvp("retention", "show", env=env).stdout.splitlines()[1:] == []


def _from(cwd, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    cwd.mkdir(parents=True, exist_ok=True)
    environment = {k: v for k, v in os.environ.items() if k != "TPVP_DATA_DIR"}
    return subprocess.run([sys.executable, "-m", "tpvp_service", *args], env={**environment, **env}, cwd=cwd,
                          capture_output=True, text=True, timeout=60)


def _fields(out: str) -> dict[str, str]:
    return {k: v.strip() for k, v in (line.split(":", 1) for line in out.strip().splitlines())}


def test_keys_and_serve_share_the_default_data_dir_from_any_working_directory(tmp_path):
    from service_testlib import wait_live
    from tpvp_service.process import free_port, serve_command, spawn

    env = {"XDG_DATA_HOME": str(tmp_path / "xdg"), "TPVP_DATABASE_URL": "", "TPVP_WARM_WORKERS": "false"}
    created = _from(tmp_path / "a", "keys", "create", "--tenant", "gh-1", env=env)
    assert created.returncode == 0, created.stderr
    fields = _fields(created.stdout)
    assert fields["data"] == str(tmp_path / "xdg" / "tpvp")
    listed = json.loads(_from(tmp_path / "b", "keys", "list", "--json", env=env).stdout)
    assert [k["id"] for k in listed] == [fields["id"]]
    (tmp_path / "c").mkdir()
    port, log = free_port(), tmp_path / "serve.log"
    with open(log, "wb") as out:
        proc = spawn(serve_command(port), env={k: v for k, v in {**os.environ, **env}.items() if k != "TPVP_DATA_DIR"},
                     inherit=False, cwd=tmp_path / "c", stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_live(proc, f"http://127.0.0.1:{port}")
        r = httpx.get(f"http://127.0.0.1:{port}/v1/plants", headers={"Authorization": f"Bearer {fields['key']}"},
                      timeout=10)
    finally:
        stop_server(proc)
    assert r.status_code == 200
    assert f"tpvp serve: data directory {tmp_path / 'xdg' / 'tpvp'}" in log.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c", "serve.log", "xdg"]
    assert [p.name for p in (tmp_path / "a").iterdir()] == []  # nothing relative to the working directory


def test_data_dir_option_and_variable_override_the_default(tmp_path):
    env = {"XDG_DATA_HOME": str(tmp_path / "xdg"), "TPVP_DATABASE_URL": ""}
    opt = _from(tmp_path / "a", "keys", "create", "--tenant", "gh-1", "--data-dir", "../mine", env=env)
    assert opt.returncode == 0, opt.stderr
    assert _fields(opt.stdout)["data"] == str(tmp_path / "mine") and (tmp_path / "mine" / "tpvp.sqlite3").exists()
    var = _from(tmp_path / "b", "keys", "create", "--tenant", "gh-2", env={**env, "TPVP_DATA_DIR": str(tmp_path / "var")})
    assert _fields(var.stdout)["data"] == str(tmp_path / "var")

    def tenants(*args: str, extra: dict[str, str] | None = None) -> list[str]:
        out = _from(tmp_path / "c", "keys", "list", "--json", *args, env={**env, **(extra or {})})
        return [k["tenant"] for k in json.loads(out.stdout)]

    assert tenants("--data-dir", str(tmp_path / "mine")) == ["gh-1"]
    assert tenants(extra={"TPVP_DATA_DIR": str(tmp_path / "var")}) == ["gh-2"]
    assert tenants("--data-dir", str(tmp_path / "mine"), extra={"TPVP_DATA_DIR": str(tmp_path / "var")}) == ["gh-1"]
    assert tenants() == [] and (tmp_path / "xdg" / "tpvp").exists()  # the default store holds neither
