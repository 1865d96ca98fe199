"""The one Settings object: ROAR_READ_URLS as a comma-separated or a JSON list; every setting documented."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from roar.settings import Settings
from tests.conftest import REPO


@pytest.mark.parametrize(
    ("value", "urls"),
    [
        ("", []),
        ("postgresql://a/roar", ["postgresql://a/roar"]),
        (" postgresql://a/roar , postgresql://b/roar ,", ["postgresql://a/roar", "postgresql://b/roar"]),
        ('["postgresql://h1,h2/roar", "postgresql://c/roar"]', ["postgresql://h1,h2/roar", "postgresql://c/roar"]),
    ],
)
def test_read_urls_from_the_environment(monkeypatch, value, urls):
    monkeypatch.setenv("ROAR_READ_URLS", value)
    assert Settings().read_urls == urls


def test_a_broken_json_list_names_what_is_wrong(monkeypatch):
    monkeypatch.setenv("ROAR_READ_URLS", '["postgresql://a/roar"')
    with pytest.raises(ValidationError, match="must be a JSON list of URLs"):
        Settings()


def test_a_bad_setting_is_a_usage_error_naming_the_variable(monkeypatch):
    from typer.testing import CliRunner

    from roar.cli import app

    monkeypatch.setenv("ROAR_API_PORT", "eighty")
    result = CliRunner().invoke(app, ["db", "url"])
    assert result.exit_code == 2 and "ROAR_API_PORT" in result.output and "Traceback" not in result.output


@pytest.mark.parametrize(
    ("variable", "value"),
    [("ROAR_API_BODY_TIMEOUT", "nan"), ("ROAR_API_MAX_BODY_BYTES", "-1"), ("ROAR_API_POOL_SIZE", "0"),
     ("ROAR_API_WORKERS", "0"), ("ROAR_READ_MAX_LAG", "inf"), ("ROAR_READ_CHECK_INTERVAL", "0"),
     ("ROAR_WORKER_POLL_INTERVAL", "-1"), ("ROAR_PREDICTION_CAP", "0")],
)  # fmt: skip
def test_a_number_out_of_its_range_is_refused_by_name(monkeypatch, variable, value):
    """NaN body timeouts made every request a 500; a zero poll interval made an idle worker spin."""
    monkeypatch.setenv(variable, value)
    with pytest.raises(ValidationError, match=variable.removeprefix("ROAR_").lower()):
        Settings()


def test_every_setting_is_documented():
    docs = " ".join(p.read_text() for p in [REPO / "README.md", *(REPO / "docs").glob("*.md")])
    undocumented = [f"ROAR_{name.upper()}" for name in Settings.model_fields if f"ROAR_{name.upper()}" not in docs]
    assert not undocumented, f"add these to a knob table in docs/: {undocumented}"


@pytest.mark.parametrize("name", ["", " ", 'roar"; DROP DATABASE roar; --', "a/b", "x?host=/tmp", "a" * 64, "ünï"])
def test_a_database_name_that_is_no_plain_identifier_is_refused_before_anything_is_created(monkeypatch, tmp_path, name):
    """Issue 23: an empty ROAR_DATABASE_NAME gave a psycopg traceback; a hostile one was created (quoted), then
    migrating it died on the URL and left the database behind."""
    from typer.testing import CliRunner

    from roar.cli import app

    monkeypatch.setenv("ROAR_DATABASE_NAME", name)
    monkeypatch.delenv("ROAR_DATABASE_URL", raising=False)
    monkeypatch.setenv("ROAR_DATA_DIR", str(tmp_path))  # should the check fail, no server of anyone else's
    result = CliRunner().invoke(app, ["status"])
    assert list(tmp_path.iterdir()) == []  # refused before a server was started
    assert result.exit_code == 2, result.output
    assert "ROAR_DATABASE_NAME" in result.output and "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


@pytest.mark.parametrize("name", ["roar", "roar_test-2", "Other.DB", "a" * 63])
def test_plain_database_names_are_taken(name):
    assert Settings(database_name=name).database_name == name


@pytest.mark.parametrize("variable", ["ROAR_WORDNET_DIR", "ROAR_DATABASE_URL", "ROAR_CITUS_VENDOR_DIR"])
def test_a_variable_set_to_nothing_is_unset(monkeypatch, variable):
    """ROAR_WORDNET_DIR= was read as the current folder ("error: . lacks WordNet's dict files")."""
    monkeypatch.setenv(variable, "")
    assert getattr(Settings(), variable.removeprefix("ROAR_").lower()) is None
