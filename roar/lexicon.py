"""Object names to categories through WordNet: the noun sense of a name, and every category above it.

WordNet 3.0 is the field's standard lexical database. An object's name
("courgette", "cutting board") is looked up as a noun; its senses are
WordNet's synsets, most frequent first. A name is ambiguous more often than
not -- "courgette" is first the plant, then the vegetable; "plate" first the
home plate of baseball -- so a sense is chosen by the *kitchen context*
(:data:`KITCHEN`: utensils, containers, tools, produce, then artifacts and
solid food): the first sense below its most specific tier, else the first
sense.
Which rule chose it, and among how many senses, is recorded with the
category (``roar.object_category.note``).

The reader is nltk's (``WordNetCorpusReader``) over WordNet's dict files,
found in this order: ``ROAR_WORDNET_DIR``; nltk's own data
(``python -m nltk.downloader wordnet`` for a user who is online); Debian's
``wordnet-base`` (``/usr/share/wordnet``), which lacks the ``lexnames`` file
nltk needs -- the dict files are copied into ROAR's cache with it (nltk
refuses links that leave its data directory). Nothing here touches the
database: :mod:`roar.db.categories` stores what this returns.
"""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEBIAN = Path("/usr/share/wordnet")
DICT_FILES = ("adj.exc", "adv.exc", "noun.exc", "verb.exc", "data.adj", "data.adv", "data.noun", "data.verb",
              "index.adj", "index.adv", "index.noun", "index.verb")  # fmt: skip
# The lexicographer files of WordNet 3.0 (lexnames(5WN)): number, name; nltk reads them from a "lexnames" file
LEXICOGRAPHER_FILES = (
    "adj.all", "adj.pert", "adv.all", "noun.Tops", "noun.act", "noun.animal", "noun.artifact", "noun.attribute",
    "noun.body", "noun.cognition", "noun.communication", "noun.event", "noun.feeling", "noun.food", "noun.group",
    "noun.location", "noun.motive", "noun.object", "noun.person", "noun.phenomenon", "noun.plant",
    "noun.possession", "noun.process", "noun.quantity", "noun.relation", "noun.shape", "noun.state",
    "noun.substance", "noun.time", "verb.body", "verb.change", "verb.cognition", "verb.communication",
    "verb.competition", "verb.consumption", "verb.contact", "verb.creation", "verb.emotion", "verb.motion",
    "verb.perception", "verb.possession", "verb.social", "verb.stative", "verb.weather", "adj.ppl",
)  # fmt: skip
SYNTACTIC = {"noun": 1, "verb": 2, "adj": 3, "adv": 4}
KITCHEN: tuple[frozenset[str], ...] = (
    frozenset({"kitchen_utensil.n.01", "utensil.n.01", "tableware.n.01", "crockery.n.01", "container.n.01",
               "vessel.n.03", "tool.n.01", "cutting_implement.n.01", "home_appliance.n.01", "furniture.n.01",
               "produce.n.01", "edible_fruit.n.01", "vegetable.n.01", "dish.n.02", "foodstuff.n.02"}),
    frozenset({"artifact.n.01", "food.n.02", "body_part.n.01", "device.n.01"}),
    frozenset({"food.n.01", "physical_entity.n.01"}),
)  # fmt: skip
"""The kitchen context, most specific first: a sense below a category of an earlier tier is preferred (the
vessel "mug" before the face, the vegetable before the plant, a board as a flat artifact before "board" as meals);
within a tier, WordNet's order (the most frequent sense first)."""


class WordNetMissing(LookupError):
    """No WordNet dict files were found; the message says how to get them."""


@dataclass(frozen=True)
class Reading:
    """How a name was read: its sense, how it was chosen, and the is-a edges from it upwards."""

    name: str
    sense: str  # a synset, e.g. zucchini.n.02
    senses: int  # how many noun senses the name has
    note: str  # "the only sense", "first sense of 3", "kitchen context: sense 2 of 2"
    parents: tuple[tuple[str, str], ...]  # (category, parent) for every category above the sense


def _lexnames() -> str:
    return "".join(f"{n:02d}\t{name}\t{SYNTACTIC[name.split('.')[0]]}\n" for n, name in enumerate(LEXICOGRAPHER_FILES))


def prepared(source: Path, cache: Path) -> Path:
    """A directory nltk can read: ``source`` itself when it has lexnames, else a cached copy that has."""
    if (source / "lexnames").is_file():
        return source
    missing = [f for f in DICT_FILES if not (source / f).is_file()]
    if missing:
        shown = ", ".join(missing) if len(missing) < len(DICT_FILES) else "dict files (data.noun, index.noun, ...)"
        raise WordNetMissing(f"{source} lacks WordNet's {shown}: point ROAR_WORDNET_DIR at WordNet 3.0's dict "
                             "folder (/usr/share/wordnet with Debian's wordnet-base), or unset it")  # fmt: skip
    target = cache / "wordnet-3.0"
    if not (target / "lexnames").is_file():
        target.mkdir(parents=True, exist_ok=True)
        for name in DICT_FILES:
            shutil.copyfile(source / name, target / name)
        (target / "lexnames").write_text(_lexnames())
    return target


def locate(configured: Path | None, cache: Path) -> Path:
    """The WordNet dict directory to read: ROAR_WORDNET_DIR, nltk's downloaded data, or Debian's package."""
    if configured is not None:
        if not configured.is_dir():
            raise WordNetMissing(f"ROAR_WORDNET_DIR is {configured}, which is no folder: point it at WordNet 3.0's "
                                 "dict files (Debian's wordnet-base puts them in /usr/share/wordnet), or unset it")
        return prepared(configured, cache)
    try:
        import nltk

        return Path(str(nltk.data.find("corpora/wordnet")))
    except LookupError:
        pass
    if (DEBIAN / "data.noun").is_file():
        return prepared(DEBIAN, cache)
    raise WordNetMissing(
        "WordNet is not installed: `apt-get install wordnet-base` (Debian, Ubuntu), or, online, "
        "`python -m nltk.downloader wordnet`; or set ROAR_WORDNET_DIR to a folder with WordNet 3.0's dict files"
    )


class Lexicon:
    """WordNet through nltk's reader, asked for the nouns ROAR's objects are named by."""

    def __init__(self, root: Path) -> None:
        import nltk
        from nltk.corpus.reader.wordnet import WordNetCorpusReader

        class Reader(WordNetCorpusReader):
            """nltk maps a WordNet that is not its downloaded one onto that one (for the Open Multilingual
            Wordnet); ROAR reads WordNet 3.0 itself and needs no mapping."""

            def map_wn(self, version: str = "wordnet") -> None:
                return None

        if str(root) not in nltk.data.path:
            nltk.data.path.insert(0, str(root))  # nltk reads only inside its data path
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "the multilingual functions are not available": not wanted here
            self.wordnet: Any = Reader(str(root), None)

    def senses(self, name: str) -> list[Any]:
        """The noun synsets of a name (spaces as WordNet's underscores; a plural found by its lemma)."""
        return list(self.wordnet.synsets(name.strip().replace(" ", "_"), pos="n"))

    def read(self, name: str) -> Reading | None:
        """The sense of ``name`` by the kitchen context, and its categories; None when WordNet lacks the noun."""
        senses = self.senses(name)
        if not senses:
            return None
        above = [set(s.name() for s in sense.closure(_up)) | {sense.name()} for sense in senses]
        tiers = [next((t for t, tier in enumerate(KITCHEN) if names & tier), len(KITCHEN)) for names in above]
        chosen = min(range(len(senses)), key=lambda i: (tiers[i], i))
        if len(senses) == 1:
            note = "the only sense"
        elif chosen > 0:
            note = f"kitchen context: sense {chosen + 1} of {len(senses)}"
        else:
            note = f"first sense of {len(senses)}"
        sense = senses[chosen]
        edges = {(s.name(), h.name()) for s in [sense, *sense.closure(_up)] for h in _up(s)}
        return Reading(name, sense.name(), len(senses), note, tuple(sorted(edges)))

    def synonyms(self, name: str) -> list[str]:
        """Other names of the senses of ``name`` ("zucchini" for "courgette"), most frequent sense first."""
        found = [lemma.replace("_", " ") for sense in self.senses(name) for lemma in sense.lemma_names()]
        return [n for n in dict.fromkeys(found) if n != name.strip().lower()]


def _up(synset: Any) -> list[Any]:
    return list(synset.hypernyms()) + list(synset.instance_hypernyms())


def read_all(lexicon: Lexicon, names: Iterable[str]) -> tuple[list[Reading], list[str]]:
    """(the readings, the names WordNet does not know)."""
    readings, unknown = [], []
    for name in names:
        reading = lexicon.read(name)
        if reading is None:
            unknown.append(name)
        else:
            readings.append(reading)
    return readings, unknown


def close_names(name: str, known: Sequence[str], lexicon: Lexicon | None) -> list[str]:
    """Known names a misspelt or new ``name`` may mean: its WordNet synonyms first, then spellings alike."""
    from difflib import get_close_matches

    synonyms = [n for n in lexicon.synonyms(name) if n in set(known)] if lexicon is not None else []
    spelled = get_close_matches(name, sorted(known), n=3, cutoff=0.75)
    return list(dict.fromkeys([*synonyms, *spelled]))


# ------------------------------------------------------------------ shipped readings (roar/data/categories.tsv)
OVERRIDES = {
    # the salad's board is a cutting board; WordNet's "board" has no such sense (it has chopping_board)
    "board": ("chopping_board", "the salad's cutting board (seed); WordNet's board has no such sense"),
}


def export(lexicon: Lexicon, names: Iterable[str], path: Path) -> int:
    """Write the readings of ``names`` as a TSV ROAR ships (``roar seed`` loads it: no WordNet needed then)."""
    lines = ["object\tsense\tnote\tparents"]
    for name in names:
        spelled, note = OVERRIDES.get(name, (name, None))
        reading = lexicon.read(spelled)
        if reading is None:
            continue
        edges = ";".join(f"{c}>{p}" for c, p in reading.parents)
        lines.append(f"{name}\t{reading.sense}\t{note or reading.note}\t{edges}")
    path.write_text("\n".join(lines) + "\n")
    return len(lines) - 1


def load_tsv(path: Path) -> list[Reading]:
    """The readings of a file :func:`export` wrote."""
    readings = []
    for line in path.read_text().splitlines()[1:]:
        name, sense, note, edges = line.split("\t")
        parents = tuple(tuple(edge.split(">", 1)) for edge in edges.split(";") if edge)
        readings.append(Reading(name, sense, 0, note, parents))  # type: ignore[arg-type]
    return readings


def main() -> None:
    """``python -m roar.lexicon FILE NAME...``: write the shipped readings of NAMEs (maintainers only)."""
    import sys

    from roar.settings import Settings

    settings = Settings()
    lexicon = Lexicon(locate(settings.wordnet_dir, settings.cache_dir))
    written = export(lexicon, sys.argv[2:], Path(sys.argv[1]))
    print(f"wrote {written} readings to {sys.argv[1]}")


if __name__ == "__main__":
    main()
