"""``lom sim experiment``: JSON shapes with the chapter beside each measurement; reports."""

import json

import pytest
from typer.testing import CliRunner

from api.cli import app as cli
from tests.e2e.conftest import seeded_database

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def database_env(tmp_path_factory, monkeypatch_module):
    with seeded_database("sqlite", tmp_path_factory.mktemp("sim")) as url:
        monkeypatch_module.setenv("LOM_DATABASE_URL", url)
        yield url


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


def invoke(*args: str):
    from storage.config import get_settings

    get_settings.cache_clear()
    return CliRunner().invoke(cli, ["sim", "experiment", *args])


def test_gait(database_env, tmp_path):
    out = tmp_path / "gait.json"
    done = invoke("gait", "--json", str(out), "--report", str(tmp_path / "r"), "--seconds", "15")
    assert done.exit_code == 0, done.output
    runs = json.loads(out.read_text())["runs"]
    assert {(r["profile"], r["gait"]) for r in runs} == {
        (p, g) for p in ("elma", "genghis") for g in ("tripod", "pair", "single")
    }
    elma_tripod = next(r for r in runs if (r["profile"], r["gait"]) == ("elma", "tripod"))
    assert elma_tripod["chapter_cycle_s"] == 2.9
    assert set(elma_tripod) >= {"controller", "cycle_s", "duty_factor", "min_stance_legs"}
    assert (tmp_path / "r" / "gait.md").read_text().startswith("# Gaits")
    assert (tmp_path / "r" / "footfall.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bandwidth(database_env, tmp_path):
    out = tmp_path / "bandwidth.json"
    done = invoke(
        "bandwidth", "--json", str(out), "--report", str(tmp_path / "r"), "--seconds", "15"
    )
    assert done.exit_code == 0, done.output
    runs = json.loads(out.read_text())["runs"]
    controllers = {r["controller"] for r in runs}
    assert controllers == {"cpg-positioning", "cpg-sequencing", "cpg-heartbeat", "afsm", "learning"}
    positioning = next(
        r for r in runs if (r["controller"], r["gait"]) == ("cpg-positioning", "single")
    )
    assert positioning["chapter_packets_per_s"] == 42.0
    assert set(positioning) >= {"packets_per_s", "utilisation_pct", "peak_pct"}
    assert (tmp_path / "r" / "bandwidth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learning(database_env, tmp_path):
    out = tmp_path / "learning.json"
    report = tmp_path / "r"
    done = invoke(
        "learning", "--json", str(out), "--report", str(report), "--seeds", "3", "--steps", "60"
    )
    assert done.exit_code == 0, done.output
    result = json.loads(out.read_text())
    assert result["seeds"] == 3
    assert set(result["cycle_std_by_step"]) == {"1", "4", "10", "50"}
    assert result["chapter_cycle_std_by_step"] == {"4": 0.96, "50": 0.097}
    assert "median_settle_step" in result
    for name in ("cycle-time.png", "visits-1.png", "visits-50.png", "learning.md"):
        assert (report / name).exists()


def test_an_unknown_robot_is_a_clear_error(database_env, tmp_path):
    done = invoke("gait", "--json", str(tmp_path / "x.json"), "--robot", "walle")
    assert done.exit_code == 1
    assert "no robot 'walle'" in done.output
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["nonsense", "--json", "x.json"],
        ["gait", "--json", "x.json", "--seconds", "5"],
        ["learning", "--json", "x.json", "--seeds", "0"],
        ["learning", "--json", "x.json", "--steps", "10"],
    ],
)
def test_bad_experiment_arguments_are_refused_and_write_nothing(database_env, tmp_path, args):
    args = [str(tmp_path / a) if a.endswith(".json") else a for a in args]
    done = invoke(*args)
    assert done.exit_code == 2
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("robots", ["0", "256", "many"])
def test_a_bad_robot_count_seeds_nothing(tmp_path, robots):
    from tests.conftest import fresh_database_url

    with fresh_database_url("sqlite", tmp_path) as url, pytest.MonkeyPatch.context() as patch:
        patch.setenv("LOM_DATABASE_URL", url)
        from storage.config import get_settings

        get_settings.cache_clear()
        done = CliRunner().invoke(cli, ["seed", "elma", "--robots", robots])
        assert done.exit_code == 2
        from storage.db import Database
        from storage.nodes import count

        database = Database.open(get_settings())
        with database.read() as session:
            assert count(session) == 0
        database.dispose()
    get_settings.cache_clear()
