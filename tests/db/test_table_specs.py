"""roar.tables describes the tables the migrations built: the merge functions' arguments, the cells, the types.

The SQL rendered from the specs (functions and triggers) is checked in test_table_sql.py."""

from __future__ import annotations

import pytest

from roar.tables import SPECS, TableSpec

KINDS = list(SPECS.values())


@pytest.mark.parametrize("spec", KINDS, ids=lambda s: s.kind)
def test_the_merge_function_takes_the_specs_columns_in_order(owner, spec: TableSpec):
    types = owner.execute(
        "SELECT array_agg(format_type(t, NULL) ORDER BY i) FROM pg_proc p, unnest(p.proargtypes) "
        "WITH ORDINALITY AS a(t, i) WHERE p.oid = %s::regproc",
        (f"roar.merge_{spec.kind}",),
    ).fetchone()[0]
    assert types == [f"{c.sql}[]" for c in spec.merge_columns]


@pytest.mark.parametrize("spec", KINDS, ids=lambda s: s.kind)
def test_a_cell_is_the_specs_keys_and_its_columns_have_the_specs_types(owner, spec: TableSpec):
    unique = owner.execute(
        "SELECT array_agg(a.attname::text ORDER BY k.i) FROM pg_constraint c, unnest(c.conkey) WITH ORDINALITY "
        "AS k(n, i) JOIN pg_attribute a ON a.attnum = k.n WHERE c.conname = %s AND a.attrelid = c.conrelid",
        (f"{spec.kind}_one_per_source",),
    ).fetchone()[0]
    assert unique == list(spec.unique_key)  # one row per (cell, source)
    assert set(spec.unique_key) == {*spec.key_names, "source"}
    columns = dict(
        owner.execute(
            "SELECT attname, format_type(atttypid, atttypmod) FROM pg_attribute "
            "WHERE attrelid = %s::regclass AND attnum > 0 AND NOT attisdropped",
            (spec.table,),
        ).fetchall()
    )
    described = (*spec.keys, *spec.values, *spec.merge_columns)
    assert {c.name: c.sql for c in described} == {c.name: columns[c.name] for c in described}
    assert spec.distribution in columns
