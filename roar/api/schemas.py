"""Request and response bodies of the REST API (pydantic v2), so the OpenAPI schema documents them."""

from __future__ import annotations

import re
import unicodedata
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    SkipValidation,
    StringConstraints,
    create_model,
)

from roar.settings import MAX_OBSERVATIONS
from roar.tables import SPECS, TableSpec
from roar.vocabulary import CONFIDENCE_MAX, CONFIDENCE_MIN, OBSERVATION_SOURCES


def valid_text(value: object) -> object:
    """Refuse strings that are not Unicode text: JSON can carry a lone surrogate, UTF-8 (and PostgreSQL) cannot."""
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise ValueError("must be valid Unicode text (it contains a lone surrogate)") from None
    return value


NAME_MAX = 200  # characters of a name, as sent and as stored


def stored_within_limit(value: str) -> str:
    """Refuse a name longer than :data:`NAME_MAX` as the database stores it (roar.clean_name: NFKC, lower case,
    NFKC): one character can become eighteen (U+FDFA), and a page of 1,000 such names was 5 MB."""
    stored = len(unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", value).lower()))
    if stored > NAME_MAX:
        raise ValueError(f"is {stored} characters as ROAR stores names (Unicode NFKC, lower case); at most {NAME_MAX}")
    return value


CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def no_control_characters(value: str) -> str:
    """Names are text: no control characters (PostgreSQL text cannot even hold NUL). Said in words: the regular
    expression pydantic would quote is no explanation."""
    if found := CONTROL.search(value):
        raise ValueError(f"must not contain control characters (found {found.group()!r} at {found.start() + 1})")
    return value


Name = Annotated[
    str,
    BeforeValidator(valid_text),
    StringConstraints(strip_whitespace=True, min_length=1, max_length=NAME_MAX),
    AfterValidator(no_control_characters),
    AfterValidator(stored_within_limit),
]
REAL_TINY = 1.1754944e-38  # the least normal value of PostgreSQL's real (float4): below it the store underflows


def storable_confidence(value: float) -> float:
    """Refuse a confidence the database's ``real`` cannot hold (5e-324 was a 422 naming no row, "underflow")."""
    if 0.0 < value < REAL_TINY:
        raise ValueError(f"is too small to store (below {REAL_TINY:g}); say 0 for none")
    return value


Confidence = Annotated[
    float, Field(ge=CONFIDENCE_MIN, le=CONFIDENCE_MAX, allow_inf_nan=False), AfterValidator(storable_confidence)
]
Source = Literal[OBSERVATION_SOURCES]  # type: ignore[valid-type]  # the database's list (roar/vocabulary.py)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # no silent coercion: false is not 0.0


# ------------------------------------------------------------------ reads
class Evidence(BaseModel):
    """ROAR's answer for one cell, with where it came from."""

    action: str
    role: str | None
    relation: bool | None = None
    p_true: float | None = Field(None, description="Probability that the object affords the action in the role.")
    confidence: float | None = None
    provenance: Literal["observed", "predicted", "missing"]
    source: str | None = Field(None, description="observed, mined, planner, sim, mixed, or predicted.")
    model_run: int | None = Field(None, description="The learner run that predicted it (predicted cells only).")


class Affordance(Evidence):
    object: str


class Feature(BaseModel):
    feature: str
    relation: bool | None
    value: float | None
    confidence: float | None
    provenance: Literal["observed", "predicted"]
    source: str
    model_run: int | None


class ObjectSummary(BaseModel):
    name: str
    description: str | None
    affordances: int
    features: int


class ObjectPage(BaseModel):
    total: int
    objects: list[ObjectSummary]


class ObjectDetail(BaseModel):
    name: str
    description: str | None
    affordances: list[Affordance]
    features: list[Feature]


class Interaction(BaseModel):
    action: str
    object: str
    other_object: str | None
    effect: str
    confidence: float | None
    provenance: Literal["observed", "predicted"]
    source: str
    model_run: int | None
    details: dict[str, Any] | None


class TableFreshness(BaseModel):
    table_name: str
    pending_changes: int = Field(..., description="Observations committed since the last finished run.")
    oldest_pending: datetime | None = None
    last_run: int | None = None
    last_learner: str | None = None
    last_finished_at: datetime | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: Literal["ok"]
    migrations: Literal["current", "behind"]
    database_id: str = Field(description="The PostgreSQL cluster's system identifier / the database name: lets a "
                             "client check that this API serves the database it reads itself.")  # fmt: skip
    freshness: list[TableFreshness]


class Suggestion(BaseModel):
    table_name: str
    model_run: int
    rank: int
    cell: dict[str, Any]
    predicted: Any
    confidence: float | None


class ModelRun(BaseModel):
    id: int
    table_name: str
    learner: str
    status: str
    started_at: datetime
    finished_at: datetime | None
    rows_trained: int | None
    cells_predicted: int | None
    params: dict[str, Any]
    metrics: dict[str, Any]


# ------------------------------------------------------------------ writes
FiniteNumber = Annotated[float, Field(allow_inf_nan=False)]
VALUE_TYPES: dict[str, Any] = {"boolean": bool, "double precision": FiniteNumber, "text": Name}  # by SQL type


def _observation(spec: TableSpec) -> type[Strict]:
    """The body of one observation of a kind of knowledge table, from its spec: the kind, the cell's keys (a
    NULL-able key may be left out), its values, a confidence and a source.

    A kind whose observation must say its value (``requested``) takes null for "ROAR, fill this cell".
    """
    fields: dict[str, Any] = {"kind": (Literal[spec.kind], ...)}
    for key in spec.keys:
        fields[key.name] = (Name | None, None) if key.nullable else (Name, ...)
    for value in spec.values:
        kind = VALUE_TYPES[value.sql]
        described = Field(..., description=f"{value.doc}, or null for a cell ROAR should fill.")
        fields[value.name] = (kind | None, described if spec.requested else None)
    fields["confidence"] = (Confidence | None, None)
    fields["source"] = (Source, "observed")
    name = "".join(word.capitalize() for word in spec.kind.split("_")) + "Observation"
    model: type[Strict] = create_model(name, __base__=Strict, __module__=__name__, **fields)
    return model


OBSERVATIONS = {kind: _observation(spec) for kind, spec in SPECS.items()}
if TYPE_CHECKING:  # a union built from the specs is no static type
    Observation = Strict
else:
    Observation = Annotated[Union[tuple(OBSERVATIONS.values())], Field(discriminator="kind")]  # noqa: UP007


# Every array a request may send is bounded (tests/api/test_openapi.py walks the schema for it): a length is
# checked before any item is, so an oversized array costs nothing to refuse.
MAX_REQUIRED = 100  # (action, role) pairs one replacement query may require
MAX_CANDIDATES = 1000  # objects one replacement query may name


class ObservationBatch(Strict):
    # The items are validated by the route, a chunk at a time (roar/api/validation.py), not here: in one
    # pydantic call 100,000 of them held the event loop for seconds. The schema documents them all the same.
    observations: list[SkipValidation[Observation]] = Field(..., min_length=1, max_length=MAX_OBSERVATIONS)


class Written(BaseModel):
    written: dict[str, int] = Field(..., description="Rows written per table.")


class RowError(BaseModel):
    row: int = Field(..., description="Index of the observation in the request (from 0).")
    message: str


class Rejected(BaseModel):
    detail: str
    errors: list[RowError] = Field(..., description="The first 20 problems, in request order.")
    error_count: int = Field(..., description="How many problems the rules found in all.")


# ------------------------------------------------------------------ taxonomy
class CategoryOf(BaseModel):
    """One category of an object: its own (depth 0, with provenance) or one above it."""

    category: str
    depth: int = Field(..., description="0: the object's own category; n: n is-a steps above it.")
    source: str | None = Field(None, description="Of the object's own categories: who said so (wordnet, observed).")
    sense: str | None = Field(None, description="How a lexicon read the object's name (a WordNet synset).")
    note: str | None = Field(None, description="How that sense was chosen: the only one, the first, the kitchen's.")


class CategoryFact(Strict):
    object: Name
    category: Name
    confidence: Confidence | None = None
    source: Source = "observed"


class CategoryFacts(Strict):
    facts: list[CategoryFact] = Field(..., min_length=1, max_length=1000)


# ------------------------------------------------------------------ replacement
class Requirement(Strict):
    action: Name
    role: Name | None = None


class ReplacementQuery(Strict):
    missing: Name = Field(..., description="The object the plan needs but the scene lacks.")
    required: list[Requirement] | None = Field(
        None,
        max_length=MAX_REQUIRED,
        description="Affordances the stand-in must have; omitted: the missing object's own observed affordances.",
    )
    candidates: list[Name] | None = Field(
        None, max_length=MAX_CANDIDATES, description="Objects present in the scene; omitted: every known object."
    )
    min_confidence: Confidence = 0.5


class Replacement(BaseModel):
    object: str
    probability: float = Field(..., description="Probability that all required affordances hold.")
    similarity: float = Field(..., description="Agreement with the missing object's observed affordances.")
    evidence: list[Evidence]


class ReplacementAnswer(BaseModel):
    missing: str
    required: list[Requirement]
    replacements: list[Replacement]
    reason: str | None = None
    unknown_candidates: list[str] = Field(default_factory=list, description="Candidates ROAR knows nothing about.")
    unanswered_cells: int = Field(
        0,
        description="With no replacement: how many required cells of the closest candidate have no answer yet "
        "(neither observed nor predicted; the learner, `roar worker`, fills them).",
    )
