"""Signed page links: the token's signature, expiry and page binding, and the server's link secret."""

from __future__ import annotations

import base64
import json
import stat

import pytest
from pydantic import ValidationError

from tpvp_service.api.links import LinkClaims, sign, verify
from tpvp_service.core.config import LINK_SECRET_FILE, Settings
from tpvp_service.errors import APIError

SECRET = b"s" * 64
PATH = "/v1/plants/p1/plans/plan_0123/view"
CLAIMS = LinkClaims("greenhouse-a", "key_abc", PATH, 2_000_000_000)


def _refused(token: str, *, secret: bytes = SECRET, path: str = PATH, now: float = 1_900_000_000) -> APIError:
    with pytest.raises(APIError) as info:
        verify(secret, token, path=path, now=now)
    return info.value


def test_a_signed_link_verifies_to_its_claims():
    assert verify(SECRET, sign(SECRET, CLAIMS), path=PATH, now=1_999_999_999) == CLAIMS


def _payload(token: str) -> dict:
    part = token.split(".")[0]
    return json.loads(base64.urlsafe_b64decode(part + "=" * (-len(part) % 4)))


def _with_payload(token: str, **changes) -> str:
    raw = json.dumps({**_payload(token), **changes}).encode()
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode() + "." + token.split(".")[1]


@pytest.mark.parametrize("change", [{"e": 2_100_000_000}, {"t": "greenhouse-b"}, {"p": "/v1/plants/p1/plans/x/view"},
                                    {"k": "key_other"}])
def test_an_altered_payload_is_refused(change):
    err = _refused(_with_payload(sign(SECRET, CLAIMS), **change))
    assert (err.status, err.code) == (401, "invalid_link")
    assert err.message.startswith("the page link's signature does not match")


@pytest.mark.parametrize("token", ["", "abc", "a.b", "..", "é.é", sign(SECRET, CLAIMS)[:-2],
                                   sign(SECRET, CLAIMS) + "x"])
def test_malformed_tokens_are_refused(token):
    assert _refused(token).code == "invalid_link"


def test_another_servers_secret_is_refused():
    assert _refused(sign(b"t" * 64, CLAIMS)).code == "invalid_link"


def test_an_expired_link_says_when_it_expired():
    err = _refused(sign(SECRET, CLAIMS), now=2_000_000_000)
    assert (err.status, err.code) == (401, "link_expired")
    assert err.message == ("the page link expired at 2033-05-18T03:33:20Z; GET the plan or registration again "
                           "for a fresh page_url")


def test_a_link_opens_only_its_page():
    err = _refused(sign(SECRET, CLAIMS), path="/v1/plants/p1/registrations/reg_1/view")
    assert (err.status, err.code) == (403, "link_not_for_this_page")
    assert err.message == f"this page link opens {PATH}, not this page"


def test_the_link_secret_is_generated_once_and_kept(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", link_secret=None)
    first = settings.link_key()
    path = tmp_path / "data" / LINK_SECRET_FILE
    assert len(first) == 64 and path.read_text().strip().encode() == first
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert Settings(data_dir=tmp_path / "data", link_secret=None).link_key() == first  # a restart keeps it
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == [LINK_SECRET_FILE]


def test_the_link_secret_setting_wins(tmp_path):
    secret = "x" * 40
    assert Settings(data_dir=tmp_path, link_secret=secret).link_key() == secret.encode()
    assert not (tmp_path / LINK_SECRET_FILE).exists()
    with pytest.raises(ValidationError, match="link_secret"):
        Settings(data_dir=tmp_path, link_secret="short")


def test_a_truncated_secret_file_is_refused(tmp_path):
    (tmp_path / LINK_SECRET_FILE).write_text("abc\n")
    with pytest.raises(ValueError, match="link secret is shorter than 32 characters"):
        Settings(data_dir=tmp_path, link_secret=None).link_key()
