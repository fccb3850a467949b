"""``lom token``: made, listed and revoked on the database, and the token then works."""

import re

from storage import tokens
from storage.config import get_settings
from storage.db import Database
from storage.types import utcnow
from tests.test_cli import run

SHAPE = re.compile(r"^lom_[0-9a-f]{12}_[A-Za-z0-9_-]{43}$")


def _check(token: str):
    database = Database.open(get_settings())
    try:
        with database.read() as s:
            return tokens.principal_for(s, token, utcnow())
    finally:
        database.dispose()


def test_first_admin_is_made_once_and_printed_once(cli_db):
    first = run("token", "first-admin")
    assert first.exit_code == 0, first.output
    token = first.stdout.strip()
    assert SHAPE.match(token)
    assert _check(token).has("admin")
    again = run("token", "first-admin")
    assert again.exit_code == 0
    assert again.stdout.strip() == ""  # nothing on stdout: no second secret
    assert "tokens exist already" in again.stderr


def test_create_list_revoke(cli_db):
    made = run("token", "create", "north wing", "-s", "write", "--site", "north", "--prefix", "nw.")
    assert made.exit_code == 0, made.output
    token = made.stdout.strip()
    principal = _check(token)
    assert (principal.sites, principal.node_prefixes) == (("north",), ("nw.",))
    token_id = token.split("_")[1]
    listed = run("token", "list")
    assert token_id in listed.stdout
    assert "north wing" in listed.stdout
    assert token not in listed.stdout  # never the secret again
    assert run("token", "revoke", token_id).exit_code == 0
    assert token_id not in run("token", "list").stdout
    assert token_id in run("token", "list", "--revoked").stdout


def test_bad_arguments_fail_cleanly(cli_db):
    unknown = run("token", "create", "x", "-s", "root")
    assert unknown.exit_code == 2
    bad_prefix = run("token", "create", "x", "-s", "read", "--prefix", "Not A Prefix")
    assert bad_prefix.exit_code == 1
    assert "node_prefixes" in bad_prefix.output
    missing = run("token", "revoke", "000000000000")
    assert missing.exit_code == 1
    assert "no token" in missing.output


def test_a_registry_token_is_made_with_its_scope(cli_db):
    made = run("token", "create", "registrar", "-s", "registry")
    assert made.exit_code == 0, made.output
    principal = _check(made.stdout.strip())
    assert principal.has("registry")
    assert not principal.has("write")
    assert not principal.limited
