"""The ARFF/MULAN reader: dense and sparse files read to the same arrays, cross-checked against scipy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.io import arff as scipy_arff

from roar.learners.arff import load_mulan, read_arff, split_values

# the shared data beside the checkout; a worktree sits one level deeper, so the nearest folder up wins
REPO = Path(__file__).resolve().parents[2]
DATA = next(
    (p / "shared" / "data" / "multilabel" for p in REPO.parents if (p / "shared" / "data").is_dir()),
    REPO.parent / "shared" / "data" / "multilabel",
)
ROWS = 25


def mulan_file(relative: str) -> Path:
    path = DATA / relative
    if not path.exists():
        pytest.skip(f"MULAN data not found at {path}")
    return path


def head(path: Path, rows: int) -> tuple[list[str], list[str]]:
    """The header lines and the first ``rows`` data lines of an ARFF file."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().lower().startswith("@data")) + 1
    data = [line for line in lines[start:] if line.strip() and not line.startswith("%")]
    return lines[:start], data[:rows]


def densify(header: list[str], row: str) -> str:
    """A sparse ARFF row written out in full: every attribute not listed is 0 (all are {0,1} here)."""
    width = sum(line.strip().lower().startswith("@attribute") for line in header)
    values = ["0"] * width
    for entry in row.strip()[1:-1].split(","):
        if entry.strip():
            index, value = entry.split()
            values[int(index)] = value
    return ",".join(values)


def scipy_arrays(path: Path, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """X and Y as scipy reads the file (labels are its last ``n_labels`` attributes, as in these MULAN files).

    Nominal values are coded as Weka does, multi-valued nominals one-hot.
    Columns are taken by position: scipy keeps the backslash of an escaped
    quote in a name (``'Swainson\\'s Thrush'``), so names cannot be matched.
    """
    data, meta = scipy_arff.loadarff(str(path))

    def columns(name: str) -> list[np.ndarray]:
        kind, values = meta[name]
        if kind != "nominal":
            return [data[name].astype(float)]
        index = np.array([values.index(v.decode()) for v in data[name]], dtype=float)
        return [index] if len(values) <= 2 else [(index == k).astype(float) for k in range(len(values))]

    names = meta.names()
    features = [c for n in names[:-n_labels] for c in columns(n)]
    return np.column_stack(features), np.column_stack([c for n in names[-n_labels:] for c in columns(n)])


def test_a_sparse_file_and_its_dense_form_read_to_the_same_arrays(tmp_path):
    header, rows = head(mulan_file("corel5k/Corel5k-train-sparse.arff"), ROWS)
    xml = mulan_file("corel5k/Corel5k.xml")
    (tmp_path / "sparse.arff").write_text("\n".join(header + rows) + "\n")
    (tmp_path / "dense.arff").write_text("\n".join(header + [densify(header, r) for r in rows]) + "\n")
    sparse = load_mulan(tmp_path / "sparse.arff", xml)
    dense = load_mulan(tmp_path / "dense.arff", xml)
    assert sp.issparse(sparse.X) and isinstance(dense.X, np.ndarray)
    assert sparse.X.shape == (ROWS, 499) and sparse.Y.shape == (ROWS, 374)
    np.testing.assert_array_equal(sparse.X.toarray(), dense.X)
    np.testing.assert_array_equal(sparse.Y, dense.Y)
    assert sparse.label_names == dense.label_names and sparse.feature_names == dense.feature_names
    # and scipy reads the dense form to the same arrays
    X, Y = scipy_arrays(tmp_path / "dense.arff", len(sparse.label_names))
    np.testing.assert_array_equal(dense.X, X)
    np.testing.assert_array_equal(dense.Y, Y)
    assert sparse.Y.sum() > 0 and sparse.X.nnz > 0  # the slice is not trivially empty


@pytest.mark.parametrize(
    ("arff", "xml"),
    [("emotions/emotions-train.arff", "emotions/emotions.xml"), ("birds/birds-train.arff", "birds/birds.xml")],
)
def test_dense_files_read_as_scipy_reads_them(tmp_path, arff, xml):
    """Numeric features, quoted label names with escaped quotes (birds); multi-valued nominals one-hot."""
    header, rows = head(mulan_file(arff), ROWS)
    (tmp_path / "slice.arff").write_text("\n".join(header + rows) + "\n")
    ours = load_mulan(tmp_path / "slice.arff", mulan_file(xml))
    X, Y = scipy_arrays(tmp_path / "slice.arff", len(ours.label_names))
    np.testing.assert_array_equal(ours.X, X)
    np.testing.assert_array_equal(ours.Y, Y)


SMALL = """% a comment
@relation 'tiny: test'
@attribute 'it\\'s numeric' numeric
@attribute colour {red, 'dark blue', green}
@attribute flag {YES,NO}
@attribute lab1 {0,1}
@attribute "lab 2" {0,1}

@data
1.5,red,NO,1,0
?,'dark blue',YES,0,?
{0 2.0, 1 green, 4 1}
{}
"""

XML = """<?xml version="1.0" encoding="utf-8"?>
<labels xmlns="http://mulan.sourceforge.net/labels">
<label name="lab1"><label name="lab 2"></label></label>
</labels>
"""


def test_quotes_missing_values_nominals_and_empty_sparse_rows(tmp_path):
    (tmp_path / "tiny.arff").write_text(SMALL)
    (tmp_path / "tiny.xml").write_text(XML)
    raw = read_arff(tmp_path / "tiny.arff")
    assert raw.relation == "tiny: test" and raw.names[0] == "it's numeric" and raw.names[-1] == "lab 2"
    assert raw.nominal[1] == ("red", "dark blue", "green")
    data = load_mulan(tmp_path / "tiny.arff", tmp_path / "tiny.xml")
    assert data.label_names == ["lab1", "lab 2"]  # nested (hierarchical) labels included
    assert data.feature_names == ["it's numeric", "colour=red", "colour=dark blue", "colour=green", "flag"]
    expected_X = np.array(
        [
            [1.5, 1, 0, 0, 1],
            [np.nan, 0, 1, 0, 0],
            [2.0, 0, 0, 1, 0],  # an omitted nominal entry is its first declared value (YES → 0)
            [0.0, 1, 0, 0, 0],
        ]
    )
    np.testing.assert_array_equal(data.X.toarray(), expected_X)
    np.testing.assert_array_equal(data.Y, [[1, 0], [0, np.nan], [0, 1], [0, 0]])


def test_split_values_respects_quotes_and_escapes():
    assert split_values('a, \'b, c\', "d\\"e", f') == ["a", "b, c", 'd"e', "f"]


def test_unsupported_attributes_and_bad_labels_are_refused(tmp_path):
    (tmp_path / "string.arff").write_text("@relation r\n@attribute s string\n@data\nx\n")
    with pytest.raises(ValueError, match="not supported"):
        read_arff(tmp_path / "string.arff")
    (tmp_path / "undeclared.arff").write_text(SMALL.replace("@attribute flag {YES,NO}", "@attribute flag {Y,N}"))
    with pytest.raises(ValueError, match="not among"):
        read_arff(tmp_path / "undeclared.arff")
    (tmp_path / "tiny.arff").write_text(SMALL.replace("@attribute lab1 {0,1}", "@attribute lab1 {0,1,2}"))
    (tmp_path / "tiny.xml").write_text(XML)
    with pytest.raises(ValueError, match="must be nominal"):
        load_mulan(tmp_path / "tiny.arff", tmp_path / "tiny.xml")
    (tmp_path / "other.xml").write_text(XML.replace("lab1", "nope"))
    with pytest.raises(ValueError, match="not attributes"):
        load_mulan(tmp_path / "tiny.arff", tmp_path / "other.xml")


MADE_UP_HEADER = """% a MULAN-style file made up here, so the reader is checked wherever the public data is not at hand
@relation 'made-up: -C -2'
@attribute colour {red,green,blue}
@attribute size numeric
@attribute 'it\\'s round' {0,1}
@attribute cut {0,1}
@attribute stack {0,1}
@data"""
MADE_UP_XML = """<?xml version="1.0" encoding="utf-8"?>
<labels xmlns="http://mulan.sourceforge.net/labels"><label name="cut"></label><label name="stack"></label></labels>
"""


def test_a_made_up_dense_and_sparse_file_read_to_the_same_known_arrays(tmp_path):
    dense_rows = ["red,0.5,1,1,0", "blue,2,0,0,1", "green,?,0,1,1"]
    sparse_rows = ["{0 red,1 0.5,2 1,3 1}", "{0 blue,1 2,4 1}", "{0 green,1 ?,3 1,4 1}"]
    (tmp_path / "dense.arff").write_text(MADE_UP_HEADER + "\n" + "\n".join(dense_rows) + "\n")
    (tmp_path / "sparse.arff").write_text(MADE_UP_HEADER + "\n" + "\n".join(sparse_rows) + "\n")
    (tmp_path / "labels.xml").write_text(MADE_UP_XML)
    dense = load_mulan(tmp_path / "dense.arff", tmp_path / "labels.xml")
    sparse = load_mulan(tmp_path / "sparse.arff", tmp_path / "labels.xml")
    assert dense.label_names == sparse.label_names == ["cut", "stack"]
    np.testing.assert_array_equal(dense.Y, [[1, 0], [0, 1], [1, 1]])
    np.testing.assert_array_equal(sparse.Y, dense.Y)
    X = sparse.X.toarray() if sp.issparse(sparse.X) else sparse.X
    np.testing.assert_array_equal(np.isnan(X), np.isnan(dense.X))
    np.testing.assert_array_equal(np.nan_to_num(X, nan=-1), np.nan_to_num(dense.X, nan=-1))
    assert dense.X.shape[0] == 3 and dense.X[0, list(dense.feature_names).index("size")] == 0.5
