"""WordNet through nltk: a name's noun sense by the kitchen context, its categories upward, its synonyms.

Needs WordNet 3.0's dict files: Debian's wordnet-base (which `.ci/run` installs), nltk's downloaded WordNet,
or ROAR_WORDNET_DIR. Without them the tests say so and skip: the shipped categories (roar/data/categories.tsv)
are what `roar seed` uses, and they are tested without WordNet.
"""

from __future__ import annotations

import pytest

from roar import lexicon
from roar.seeding import CATEGORIES


@pytest.fixture(scope="module")
def wordnet(tmp_path_factory) -> lexicon.Lexicon:
    try:
        root = lexicon.locate(None, tmp_path_factory.mktemp("cache"))
    except lexicon.WordNetMissing as exc:
        pytest.skip(f"{exc} (.ci/run installs wordnet-base)")
    return lexicon.Lexicon(root)


def test_the_kitchen_context_chooses_the_vegetable_not_the_plant(wordnet):
    courgette = wordnet.read("courgette")
    assert courgette is not None and courgette.sense == "zucchini.n.02" and courgette.note.startswith("kitchen")
    assert ("vegetable.n.01", "produce.n.01") in courgette.parents
    plate = wordnet.read("plate")
    assert plate is not None and plate.sense == "plate.n.04"  # a dish, not home plate
    knife = wordnet.read("knife")
    assert knife is not None and knife.note == "first sense of 3"


def test_unknown_names_and_synonyms(wordnet):
    readings, unknown = lexicon.read_all(wordnet, ["cleaver", "blorf"])
    assert [r.name for r in readings] == ["cleaver"] and unknown == ["blorf"]
    assert "zucchini" in wordnet.synonyms("courgette")
    assert lexicon.close_names("courgette", ["zucchini", "cucumber"], wordnet) == ["zucchini"]
    assert lexicon.close_names("bananna", ["banana", "board"], None) == ["banana"]


def test_the_shipped_readings_are_what_wordnet_says(wordnet, tmp_path):
    shipped = {r.name: r for r in lexicon.load_tsv(CATEGORIES)}
    again = tmp_path / "categories.tsv"
    lexicon.export(wordnet, list(shipped), again)
    assert {r.name: (r.sense, r.parents) for r in lexicon.load_tsv(again)} == {
        n: (r.sense, r.parents) for n, r in shipped.items()}  # fmt: skip


def test_dict_files_without_lexnames_are_prepared_once(tmp_path):
    source = tmp_path / "dict"
    source.mkdir()
    for name in lexicon.DICT_FILES:
        (source / name).write_text("")
    root = lexicon.prepared(source, tmp_path / "cache")
    assert root == tmp_path / "cache" / "wordnet-3.0" and (root / "lexnames").read_text().startswith("00\tadj.all\t3")
    assert len((root / "lexnames").read_text().splitlines()) == 45
    assert lexicon.prepared(root, tmp_path / "elsewhere") == root  # a folder with lexnames is read as it is
    (tmp_path / "empty").mkdir()
    with pytest.raises(lexicon.WordNetMissing, match=r"data\.noun"):
        lexicon.prepared(tmp_path / "empty", tmp_path / "cache2")


def test_a_wordnet_dir_that_is_no_folder_or_holds_no_dict_files_says_what_to_set(tmp_path):
    with pytest.raises(lexicon.WordNetMissing, match=r"ROAR_WORDNET_DIR is .*nowhere, which is no folder.*unset it"):
        lexicon.locate(tmp_path / "nowhere", tmp_path / "cache")
    (tmp_path / "empty").mkdir()
    with pytest.raises(lexicon.WordNetMissing, match=r"lacks WordNet's dict files .*point ROAR_WORDNET_DIR"):
        lexicon.locate(tmp_path / "empty", tmp_path / "cache")
    (tmp_path / "empty" / "data.noun").write_text("")
    with pytest.raises(lexicon.WordNetMissing, match=r"lacks WordNet's adj\.exc, .*index\.verb:"):  # the ones missing
        lexicon.locate(tmp_path / "empty", tmp_path / "cache")
