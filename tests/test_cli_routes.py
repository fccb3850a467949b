"""``lom route`` and ``lom agent`` over the seeded laboratory, on each database."""

import json

import pytest

from api.cli import app
from lom.access import SYSTEM, Principal
from lom.errors import NotFound
from storage import orm
from storage.config import get_settings
from storage.db import Database
from storage.runtime import agents
from tests.test_cli import runner


def run(*args):
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def seeded():
    run("db", "upgrade")
    run("seed", "elma")


def test_route_speaks_the_steps(cli_db):
    seeded()
    out = run("route", "lab-access", "seminar-room", "--step-free")
    assert "cost 15, 5 hops" in out
    assert "Take the lift to the second floor, arriving at Second-floor landing." in out
    answer = json.loads(run("route", "lab-access", "seminar-room", "--k", "3", "--json"))
    assert [answer["cost"]] + [r["cost"] for r in answer["alternatives"]] == [13.0, 15.0]


def test_agent_locate_finds_the_tag(cli_db):
    seeded()
    out = run("agent", "locate", "tag-1001", "--from", "seminar-room")
    assert "done after" in out
    assert "found at lab-store" in out
    job = json.loads(run("agent", "nearest", "telephone", "--from", "lab-access", "--json"))
    assert job["result"]["found"]["node"] == "lab-office"


def test_an_agent_sent_from_the_command_line_is_the_servers_own(cli_db):
    seeded()
    job = json.loads(run("agent", "locate", "tag-1001", "--from", "seminar-room", "--json"))
    database = Database.open(get_settings())
    try:
        with database.read() as session:
            row = session.get(orm.AgentJob, job["id"])
            assert row is not None
            assert row.token_id == SYSTEM.key == "server"
            assert agents.get(session, job["id"], SYSTEM).model_dump(mode="json") == job
            with pytest.raises(NotFound):  # not the anonymous caller's, holding its id or not
                agents.get(session, job["id"], Principal.anonymous(may_read=True))
    finally:
        database.dispose()


def test_bad_routes_and_agents_fail_cleanly(cli_db):
    seeded()
    for args, said in [
        (["route", "lab-access", "nowhere"], "no node 'nowhere'"),
        (["route", "lab-access", "seminar-room", "--avoid", "lift,stairs"], "no route"),
        (["agent", "locate", "tag-1001", "--from", "nowhere"], "no node 'nowhere'"),
        (["agent", "locate", "tag-1001", "--from", "seminar-room", "--budget", "2"], "budget of 2"),
    ]:
        result = runner.invoke(app, args)
        assert result.exit_code == 1, args
        assert said in result.output, result.output
