"""The lom command, against a real database of each kind."""

import json
import subprocess
import sys

from typer.testing import CliRunner

from api.cli import app

runner = CliRunner()


def run(*args):
    result = runner.invoke(app, list(args))
    return result


def test_an_unknown_revision_is_one_line_naming_the_newest(cli_db):
    from storage import migrate

    refused = run("db", "upgrade", "9999")
    assert refused.exit_code == 2
    assert "Can't locate revision identified by '9999'" in refused.output
    assert f"the newest is {migrate.head()}" in refused.output
    assert "Traceback" not in refused.output
    upgraded = run("db", "upgrade")
    assert upgraded.exit_code == 0
    assert f"database at revision {migrate.head()}" in upgraded.output


def test_upgrade_seed_list_show_export_import(cli_db, tmp_path):
    assert run("db", "upgrade").exit_code == 0
    seeded = run("seed", "elma")
    assert seeded.exit_code == 0, seeded.output
    assert "seeded 19 nodes" in seeded.output
    again = run("seed", "elma")
    assert "nothing seeded" in again.output
    listed = run("nodes", "list", "--limit", "100")
    assert "elma-leg-r3" in listed.output
    shown = run("nodes", "show", "elma-head")
    assert json.loads(shown.output)["id"] == "elma-head"
    out = tmp_path / "site.json"
    assert run("export", "-o", str(out)).exit_code == 0
    exported = json.loads(out.read_text())
    assert len(exported["nodes"]) == 19
    refused = run("import", str(out))
    assert refused.exit_code == 1
    assert "already exists" in refused.output
    upserted = run("import", str(out), "--upsert")
    assert upserted.exit_code == 0, upserted.output
    assert '"nodes_replaced": 19' in upserted.output
    for phase in ("parsing site.json", "validating and writing nodes", "checking edges"):
        assert phase in upserted.output, upserted.output
    assert "19/19" in upserted.output


def test_missing_node_and_bad_file_fail_cleanly(cli_db, tmp_path):
    assert run("nodes", "show", "nobody").exit_code == 1
    broken = tmp_path / "broken.json"
    broken.write_text('{"nodes": [{"id": "Bad Id"}]}')
    result = run("import", str(broken))
    assert result.exit_code == 1
    assert "nodes[0].id: String should match pattern" in result.output
    assert "nodes[0].name: Field required" in result.output
    not_json = tmp_path / "not.json"
    not_json.write_text("{nodes")
    assert run("import", str(not_json)).exit_code == 1


def test_version_and_a_quick_start():
    from importlib.metadata import version

    shown = run("--version")
    assert shown.exit_code == 0
    assert shown.output.strip() == f"lom {version('lom-server')}"
    # what `lom --help` and the HTTP commands load: no database, 3D, plot or numba library
    probe = "import sys, api.cli; print(sorted(m for m in HEAVY if m in sys.modules))"
    loaded = subprocess.run(
        [sys.executable, "-c", f"HEAVY = {HEAVY!r}; {probe}"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert loaded.stdout.strip() == "[]"


HEAVY = ("sqlalchemy", "numba", "trimesh", "matplotlib", "numpy", "fastapi", "uvicorn", "scipy")


def test_a_database_without_its_schema_is_named_in_one_line(backend, tmp_path, monkeypatch):
    from storage.config import get_settings
    from tests.conftest import fresh_database_url

    with fresh_database_url(backend, tmp_path, migrated=False) as url:
        monkeypatch.setenv("LOM_DATABASE_URL", url)
        get_settings.cache_clear()
        try:
            for args in (("nodes", "list"), ("token", "first-admin"), ("serve",)):
                refused = run(*args)
                assert refused.exit_code == 2, refused.output
                assert "run `lom db upgrade` first" in refused.output
                assert len(refused.output.strip().splitlines()) == 1
                assert "Traceback" not in refused.output
            if backend == "sqlite":
                assert not list(tmp_path.iterdir())  # no empty file made on the way
            assert run("db", "upgrade").exit_code == 0
            assert run("nodes", "list").exit_code == 0
        finally:
            get_settings.cache_clear()


def test_a_cut_short_bundle_is_named_with_where_it_ends(cli_db, tmp_path):
    bundle = tmp_path / "cut.json"
    bundle.write_bytes(b'{"nodes": [{"id": "a", "name": "A"}, {"id": "b"')
    refused = run("import", str(bundle))
    assert refused.exit_code == 1
    assert "it ends at byte 47, before the document does (cut short?)" in refused.output
    assert "TAPE_ERROR" not in refused.output


def test_a_bundle_nested_past_any_parser_is_refused_in_one_line(cli_db, tmp_path):
    bundle = tmp_path / "deep.json"
    bundle.write_bytes(b'{"nodes": ' + b"[" * 100_000 + b"]" * 100_000 + b"}")
    refused = run("import", str(bundle))
    assert refused.exit_code == 1
    assert refused.output.count("error:") == 1, refused.output
    assert "Traceback" not in refused.output
