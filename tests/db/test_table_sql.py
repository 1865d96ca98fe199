"""roar.db.table_sql renders what the migrations installed: each kind's triggers and functions, from its spec."""

from __future__ import annotations

import pytest

from roar.db import table_sql
from roar.tables import SPECS, TableSpec

KINDS = list(SPECS.values())
FUNCTIONS = [f for spec in KINDS for f in table_sql.functions(spec)]


@pytest.mark.parametrize("spec", KINDS, ids=lambda s: s.kind)
def test_the_rendered_triggers_are_the_installed_ones(owner, spec: TableSpec):
    installed = dict(
        owner.execute(
            "SELECT tgname, pg_get_triggerdef(oid) FROM pg_trigger WHERE tgrelid = %s::regclass AND NOT tgisinternal",
            (spec.table,),
        ).fetchall()
    )
    assert installed == table_sql.triggers(spec)
    always = owner.execute(
        "SELECT array_agg(tgname::text ORDER BY tgname) FROM pg_trigger WHERE tgrelid = %s::regclass "
        "AND NOT tgisinternal AND tgenabled = 'A'",
        (spec.table,),
    ).fetchone()[0]
    assert always == sorted(table_sql.always_enabled(spec))  # the outbox records a replica session's writes too


@pytest.mark.parametrize("function", FUNCTIONS, ids=lambda f: f.name)
def test_the_rendered_functions_are_the_installed_ones(owner, function: table_sql.Function):
    installed = owner.execute(
        "SELECT p.prosrc, pg_get_function_arguments(p.oid), pg_get_function_result(p.oid), l.lanname, "
        "p.provolatile::text, p.prosecdef, pg_get_userbyid(p.proowner), p.proconfig "
        "FROM pg_proc p JOIN pg_language l ON l.oid = p.prolang "
        "WHERE p.proname = %s AND p.pronamespace = 'roar'::regnamespace",
        (function.name.removeprefix("roar."),),
    ).fetchall()
    settings = [table_sql.SEARCH_PATH, *function.settings]
    assert installed == [(function.source, function.arguments, function.result, function.language, function.volatility,
                          function.security_definer, function.owner, settings)]  # fmt: skip


def test_every_kind_has_its_rules_and_the_migration_text_renders_every_function():
    assert set(table_sql.RULES) == set(SPECS)
    text = table_sql.migration_text()
    assert all(f"CREATE OR REPLACE FUNCTION {f.name}(" in text for f in FUNCTIONS)
