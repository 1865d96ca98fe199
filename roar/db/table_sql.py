"""The SQL of a knowledge table, rendered from its :class:`~roar.tables.TableSpec` (issue 24, item 1).

Every knowledge table has the same machinery around its cells: a rule function (``roar.<kind>_problems``,
the database's checks of a batch, worded by ``roar.problem_message``), a set-based merge
(``roar.merge_<kind>``, what ``roar import`` and the API write through), a row validation
(``roar.validate_<kind>``, what a client's own INSERT or UPDATE goes through) and eight triggers (the outbox,
the guards of predicted rows, the row validation). Its shape -- which columns name the cell, which are names,
which name objects, which hold the value -- was restated in each of them by hand; here it is rendered from
the spec. What is the kind's own (which registry its rules join, the rules themselves, a registration the merge
does besides objects) is :data:`RULES`, the only hand-written SQL of a kind.

``tests/db/test_table_sql.py`` checks that what the migrations installed is what this module renders: the
triggers exactly as ``pg_get_triggerdef`` prints them, the functions' bodies (``prosrc``), arguments, results
and attributes. Migration 0021 installed the rendered functions; a change to a spec or to this module is a
new migration, whose text is what ``python -m roar.db.table_sql`` prints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from roar.tables import CONFIDENCE, SOURCE, SPECS, Column, TableSpec

SEARCH_PATH = "search_path=pg_catalog, pg_temp"  # as pg_proc.proconfig holds it (every function since 0009)
MERGE_SETTINGS = ("work_mem=64MB",)  # the merges' sorts and hashes of a 50,000-row batch stay in memory (0022)
OPS = ("INSERT", "UPDATE", "DELETE")


def writes_locked(table: str) -> str:
    """The merge's first statement: the lock its insert takes anyway, taken before the rules are read (0027).

    A merge checks a batch against ``roar.action`` (roles, effects, arity) or ``roar.feature`` (kinds) and then
    writes. A change of those that removes what a stored row uses is refused by its guard, which sees committed
    rows only: between a merge's check and its commit, a role could go and the row keep it. Held from before the
    check, this lock makes the guard's ``SHARE`` lock wait for the merge's commit (and then see its rows), and a
    merge that starts after the guard's lock wait for its commit (and then read the new roles). On Citus neither
    is taken (a lock of a distributed table goes to every shard): the race stays there (docs/scaling.md).
    """
    return (
        "    IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL THEN\n"
        f"        LOCK TABLE {table} IN ROW EXCLUSIVE MODE;  -- before the rules are read: see the guards (0027)\n"
        "    END IF;\n"
    )


def _override(file: str, table: str) -> str:
    """A kind's hand-written merge (a file beside this module), with the statement every merge starts with."""
    marker = "-- {writes_locked}: roar.db.table_sql.writes_locked renders the merges' first statement here\n"
    text = Path(__file__).with_name(file).read_text()
    assert marker in text, f"{file} lacks the line {marker!r}"
    return text.replace(marker, writes_locked(table))


@dataclass(frozen=True)
class KindRules:
    """What a kind checks and registers besides its shape: SQL, written by hand.

    ``lookup``: the registry the rules read, as ``(select list, join)`` over the batch ``u``; ``rules``: one
    SELECT of ``(n, code, args)`` over the checked batch ``c`` per rule, in the order they are reported;
    ``merge_registers``: statements the merge runs before it registers the objects; ``validate_checks``:
    statements the row validation runs after the rules; ``merge_body``: a merge of the kind's own in place of
    the rendered one -- ``roar.action_object``'s (migration 0022, ``merge_action_object.sql``), whose rules
    depend on (action, role, source) alone, checks one row of each such triple, and stores the cells of objects
    with none yet by a plain INSERT (ingest at the speed of an insert, issue 26).
    """

    lookup: tuple[str, str]
    rules: tuple[str, ...]
    merge_registers: str = ""
    validate_checks: str = ""
    merge_body: str = ""  # the kind's whole merge, written by hand where it outgrew the rendered one


RULES: dict[str, KindRules] = {
    "action_object": KindRules(
        lookup=("a.name AS known, a.roles AS declared", "LEFT JOIN roar.action a ON a.name = u.action"),
        rules=(
            "SELECT n, 'unknown_action', ARRAY[action] FROM c WHERE action IS NOT NULL AND known IS NULL",
            "SELECT n, 'undeclared_role', ARRAY[action, role, array_to_string(declared, ', ')] FROM c\n"
            "              WHERE known IS NOT NULL AND role IS NOT NULL AND NOT role = ANY (declared)",
        ),
        merge_body=_override("merge_action_object.sql", "roar.action_object"),
    ),
    "object_feature": KindRules(
        lookup=(
            "f.kind AS declared,\n"
            "                      CASE WHEN u.value IS NOT NULL THEN 'numeric' WHEN u.relation IS NOT NULL "
            "THEN 'boolean' END\n"
            "                          AS kind",
            "LEFT JOIN roar.feature f ON f.name = u.feature",
        ),
        rules=(
            "SELECT n, 'relation_and_value', '{}' FROM c WHERE relation IS NOT NULL AND value IS NOT NULL",
            "SELECT n, 'feature_kind', ARRAY[feature, declared] FROM c\n"
            "              WHERE kind IS NOT NULL AND declared IS NOT NULL AND kind <> declared",
            "SELECT min(n), 'feature_mixed', ARRAY[feature] FROM c WHERE kind IS NOT NULL\n"
            "              GROUP BY feature HAVING count(DISTINCT kind) > 1",
        ),
        merge_registers=(
            "    INSERT INTO roar.feature (name, kind)\n"
            "    SELECT u.f, coalesce(max(CASE WHEN u.v IS NOT NULL THEN 'numeric' WHEN u.rel IS NOT NULL THEN "
            "'boolean' END),\n"
            "                         'boolean')\n"
            "    FROM unnest(f, relations, vals) AS u(f, rel, v) GROUP BY u.f ON CONFLICT (name) DO NOTHING;\n"
        ),
        validate_checks=(
            "    IF NOT roar.finite(NEW.value) THEN\n"
            "        PERFORM roar.raise_problem('not_finite', ARRAY['feature value', NEW.value::text]);\n"
            "    END IF;\n"
            "    PERFORM roar.ensure_feature(NEW.feature, CASE WHEN NEW.value IS NOT NULL THEN 'numeric' "
            "ELSE 'boolean' END);\n"
        ),
    ),
    "interaction": KindRules(
        lookup=(
            "a.name AS known, a.arity, a.effects AS declared",
            "LEFT JOIN roar.action a ON a.name = u.action",
        ),
        rules=(
            "SELECT n, 'unknown_action', ARRAY[action] FROM c WHERE action IS NOT NULL AND known IS NULL",
            "SELECT n, 'pair_needs_other', ARRAY[action] FROM c WHERE arity = 2 AND other_object IS NULL",
            "SELECT n, 'single_no_other', ARRAY[action] FROM c WHERE arity = 1 AND other_object IS NOT NULL",
            "SELECT n, 'undeclared_effect', ARRAY[effect, action, array_to_string(declared, ', ')] FROM c\n"
            "              WHERE known IS NOT NULL AND effect IS NOT NULL AND NOT effect = ANY (declared)",
        ),
    ),
}


@dataclass(frozen=True)
class Function:
    """A function as the catalogue describes it, and the DDL that installs it."""

    name: str  # schema-qualified
    arguments: str  # as pg_get_function_arguments prints them
    result: str  # as pg_get_function_result prints it
    language: str
    volatility: str  # pg_proc.provolatile: 's' stable, 'v' volatile
    security_definer: bool
    owner: str
    body: str
    settings: tuple[str, ...] = field(default=())  # besides the search path, as pg_proc.proconfig holds them

    @property
    def source(self) -> str:
        """The body as ``pg_proc.prosrc`` holds it (from the line after ``$$``)."""
        return f"\n{self.body}"

    def ddl(self) -> str:
        volatility = {"s": " STABLE", "v": ""}[self.volatility]
        definer = " SECURITY DEFINER" if self.security_definer else ""
        return (
            f"CREATE OR REPLACE FUNCTION {self.name}({self.arguments}) RETURNS {self.result}\n"
            f"    LANGUAGE {self.language}{volatility}{definer}\n"
            f"    SET search_path TO 'pg_catalog', 'pg_temp'\n"
            + "".join(f"    SET {name} TO '{value}'\n" for name, value in (s.split("=", 1) for s in self.settings))
            + f"    AS $${self.source}$$;\n"
        )


def _short(column: Column) -> str:
    """A name column's local variable in the merge (``a`` for action, ``oo`` for other_object): never a column's
    name, which PL/pgSQL would confuse with it."""
    return "".join(word[0] for word in column.name.split("_"))


def _arguments(columns: tuple[Column, ...]) -> str:
    return ", ".join(f"{c.argument} {c.sql}[]" for c in columns)


def _union(selects: list[str]) -> str:
    return "\n    UNION ALL ".join(selects)


def problems(spec: TableSpec) -> Function:
    """``roar.<kind>_problems``: every problem of a batch as (row number, code, arguments), one rule each."""
    rules = RULES[spec.kind]
    columns = spec.problem_columns
    names = ", ".join(c.name for c in columns)
    selects = [f"SELECT n, 'empty', ARRAY['{k.name}'] FROM c WHERE {k.name} IS NULL" for k in spec.keys
               if not k.nullable]  # fmt: skip
    selects += list(rules.rules)
    selects.append(
        "SELECT d.n, 'duplicate', ARRAY[g.first::text]\n"
        "              FROM (SELECT min(c.n) AS first, array_agg(c.n) AS ns FROM c\n"
        f"                    GROUP BY {', '.join(spec.key_names)}, source HAVING count(*) > 1) g, "
        "unnest(g.ns) AS d(n)\n"
        "              WHERE d.n <> g.first"
    )
    lookup, join = rules.lookup
    body = (
        f"    WITH c AS (SELECT u.*, {lookup}\n"
        f"               FROM unnest({', '.join(c.argument for c in columns)})\n"
        f"                    WITH ORDINALITY AS u({names}, n)\n"
        f"               {join})\n"
        f"    {_union(selects)}\n"
    )
    return Function(f"roar.{spec.kind}_problems", _arguments(columns), "TABLE(n bigint, code text, args text[])",
                    "sql", "s", False, "roar_owner", body)  # fmt: skip


def _registered_objects(spec: TableSpec) -> str:
    """The distinct objects of a cleaned batch, for ``roar.register_objects``."""
    objects = spec.objects
    if len(objects) == 1:
        return f"ARRAY(SELECT DISTINCT x FROM unnest({_short(objects[0])}) AS x)"
    parts = [f"SELECT x FROM unnest({_short(c)}) AS x" + (" WHERE x IS NOT NULL" if c.nullable else "")
             for c in objects]  # fmt: skip
    return f"ARRAY({' UNION '.join(parts)})"


def merge(spec: TableSpec) -> Function:
    """``roar.merge_<kind>``: a batch cleaned, checked whole (refused on its first problem), its objects registered
    and upserted in key order, unchanged rows left alone."""
    names = (*spec.names, SOURCE)
    short = {c.name: _short(c) for c in names}
    columns = spec.merge_columns
    cleaned = ", ".join(
        "array_agg(coalesce(u.s, 'observed') ORDER BY u.n)" if c is SOURCE else
        f"array_agg(roar.clean_name(u.{short[c.name]}) ORDER BY u.n)" for c in names
    )  # fmt: skip
    arrays = ", ".join(short.get(c.name, c.argument) for c in spec.problem_columns)
    checks = [f"SELECT * FROM roar.{spec.kind}_problems({arrays})"]
    checks += [f"SELECT * FROM roar.blank_names({c.argument}, '{c.name}')" for c in spec.names
               if c.nullable or c in spec.values]  # fmt: skip
    updated = (*spec.values, CONFIDENCE, *spec.measurements)
    locals_ = ", ".join(short.values())
    body = (
        "DECLARE\n    written bigint;\n"
        + "".join(f"    {short[c.name]} text[];\n" for c in names)
        + "BEGIN\n"
        + writes_locked(spec.table)
        + f"    PERFORM roar.check_batch_shape(ARRAY[{', '.join(f'cardinality({c.argument})' for c in columns)}], "
        "sources);\n"
        f"    SELECT {cleaned}\n"
        f"    INTO {locals_}\n"
        f"    FROM unnest({', '.join(c.argument for c in names)}) WITH ORDINALITY AS u({locals_}, n);\n"
        "    PERFORM roar.refuse_batch((\n"
        "        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n"
        f"        FROM ({chr(10).join([checks[0], *(f'              UNION ALL {c}' for c in checks[1:])])}) p "
        "ORDER BY p.n LIMIT 1));\n"
        f"{RULES[spec.kind].merge_registers}"
        f"    PERFORM roar.register_objects({_registered_objects(spec)});\n"
        f"    INSERT INTO {spec.table} AS t ({', '.join(c.name for c in columns)})\n"
        f"    SELECT {', '.join(f'u.{c.name}' for c in columns)}\n"
        f"    FROM unnest({', '.join(short.get(c.name, c.argument) for c in columns)}) WITH ORDINALITY "
        f"AS u({', '.join(c.name for c in columns)}, n)\n"
        f"    ORDER BY {', '.join(f'u.{k}' for k in spec.unique_key)}"
        "  -- rows locked in key order: concurrent batches over the same cells cannot deadlock\n"
        f"    ON CONFLICT ON CONSTRAINT {spec.kind}_one_per_source\n"
        f"    DO UPDATE SET {', '.join(f'{c.name} = EXCLUDED.{c.name}' for c in updated)}, "
        "updated_at = EXCLUDED.updated_at\n"
        f"    WHERE ({', '.join(f't.{c.name}' for c in updated)}) IS DISTINCT FROM "
        f"({', '.join(f'EXCLUDED.{c.name}' for c in updated)});\n"
        "    GET DIAGNOSTICS written = ROW_COUNT;\n    RETURN written;\nEND\n"
    )
    return Function(f"roar.merge_{spec.kind}", _arguments(columns), "bigint", "plpgsql", "v", True,
                    "roar_bulk_writer", RULES[spec.kind].merge_body or body, MERGE_SETTINGS)  # fmt: skip


def validate(spec: TableSpec) -> Function:
    """``roar.validate_<kind>()``: a client's row normalised, checked by the kind's rules (the merge's), its
    provenance decided (``roar.decide_provenance``) and its objects registered."""
    optional = {c.name for c in spec.names if c.nullable or c in spec.values}

    def each(column: Column, statement: str) -> str:
        if column.name not in optional:
            return f"    {statement}\n"
        return f"    IF NEW.{column.name} IS NOT NULL THEN\n        {statement}\n    END IF;\n"

    label = ", ".join(f"coalesce(NEW.{k.name}, '-')" if k.nullable else f"NEW.{k.name}" for k in spec.keys)
    new = ", ".join(f"NEW.{v}" for v in spec.value_names)
    old = ", ".join(f"OLD.{v}" for v in spec.value_names)
    changed = f"{new} IS DISTINCT FROM {old}" if len(spec.values) == 1 else f"({new}) IS DISTINCT FROM ({old})"
    arrays = ", ".join(f"ARRAY[NEW.{c.name}]" for c in spec.problem_columns)
    body = (
        "DECLARE\n    decided roar.provenance;\n    updating boolean := TG_OP = 'UPDATE';\nBEGIN\n"
        + "".join(each(c, f"NEW.{c.name} := roar.normalize_name(NEW.{c.name}, '{c.name}');")
                  for c in sorted(spec.names, key=lambda c: c.name in optional))
        + "    PERFORM roar.raise_problem(p.code, p.args)\n"
        f"    FROM roar.{spec.kind}_problems({arrays}) p\n"
        "    LIMIT 1;\n"
        "    PERFORM roar.check_confidence(NEW.confidence);\n"
        f"{RULES[spec.kind].validate_checks}"
        "    decided := roar.decide_provenance(\n"
        f"        TG_OP, format('{'/'.join('%s' for _ in spec.keys)}', {label}),\n"
        f"        CASE WHEN updating THEN {changed} END,\n"
        "        NEW.source, NEW.model_run, NEW.confidence,\n"
        "        CASE WHEN updating THEN OLD.source END, CASE WHEN updating THEN OLD.model_run END,\n"
        "        CASE WHEN updating THEN OLD.confidence END);\n"
        "    NEW.source := decided.source;\n    NEW.model_run := decided.model_run;\n"
        "    NEW.confidence := decided.confidence;\n"
        + "".join(each(c, f"PERFORM roar.ensure_object(NEW.{c.name});") for c in spec.objects)
        + "    NEW.updated_at := now();\n    RETURN NEW;\nEND\n"
    )
    return Function(f"roar.validate_{spec.kind}", "", "trigger", "plpgsql", "v", False, "roar_owner", body)


def functions(spec: TableSpec) -> tuple[Function, ...]:
    return problems(spec), merge(spec), validate(spec)


def always_enabled(spec: TableSpec) -> set[str]:
    """The triggers that fire whatever the session's ``session_replication_role`` (``ENABLE ALWAYS``): the
    outbox's. A merge's bulk insert runs as a replica's, which skips the per-row key checks (migration 0026);
    the outbox must still record it."""
    return {f"{spec.kind}_change_{op.lower()}" for op in OPS}


def triggers(spec: TableSpec) -> dict[str, str]:
    """The table's eight triggers, by name, as ``pg_get_triggerdef`` prints them."""
    kind, table, keys = spec.kind, spec.table, spec.key_names
    quoted = ", ".join(f"'{k}'" for k in keys)
    row = f"BEFORE UPDATE ON {table} FOR EACH ROW"
    found: dict[str, str] = {}
    for op in OPS:
        rows = "OLD" if op == "DELETE" else "NEW"
        found[f"{kind}_change_{op.lower()}"] = (
            f"CREATE TRIGGER {kind}_change_{op.lower()} AFTER {op} ON {table} "
            f"REFERENCING {rows} TABLE AS changed_rows FOR EACH STATEMENT "
            f"EXECUTE FUNCTION roar.record_change('skip_predicted', {quoted})"
        )
    for guard, name in (("move", "guard_prediction_move"), ("clash", "validate_prediction_clash")):
        found[f"{kind}_{name}"] = (f"CREATE TRIGGER {kind}_{name} {row} WHEN ((old.source = 'predicted'::text)) "
                                   f"EXECUTE FUNCTION roar.guard_prediction_update('{guard}', {quoted})")  # fmt: skip
    emptied = " AND ".join(f"(new.{v} IS NULL)" for v in spec.value_names)
    held = " OR ".join(f"(old.{v} IS NOT NULL)" for v in spec.value_names)
    held = held if len(spec.values) == 1 else f"({held})"
    found[f"{kind}_keep_on_request"] = (
        f"CREATE TRIGGER {kind}_keep_on_request {row} WHEN (((CURRENT_USER = 'roar_bulk_writer'::name) AND "
        f"{emptied} AND {held})) EXECUTE FUNCTION roar.skip_row()"
    )
    client = "(CURRENT_USER <> 'roar_bulk_writer'::name)"
    found[f"{kind}_validate"] = (f"CREATE TRIGGER {kind}_validate BEFORE INSERT ON {table} FOR EACH ROW WHEN "
                                 f"({client}) EXECUTE FUNCTION roar.validate_{kind}()")  # fmt: skip
    same_cell = " AND ".join(f"(NOT (new.{k} IS DISTINCT FROM old.{k}))" for k in keys)
    learner = ("(CURRENT_USER = 'roar_learner'::name) AND (old.source = 'predicted'::text) AND "
               "(new.source = 'predicted'::text) AND (new.model_run IS NOT NULL)")  # fmt: skip
    found[f"{kind}_validate_update"] = (
        f"CREATE TRIGGER {kind}_validate_update {row} WHEN (({client} AND (NOT ({learner} AND {same_cell})))) "
        f"EXECUTE FUNCTION roar.validate_{kind}()"
    )
    return found


def migration_text() -> str:
    """The rendered functions of every kind, as a migration installs them (each as its owner)."""
    return "\n".join(f"-- as {f.owner}\n{f.ddl()}" for spec in SPECS.values() for f in functions(spec))


if __name__ == "__main__":
    print(migration_text())
