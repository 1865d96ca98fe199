"""Reading MULAN multi-label data: ARFF files, dense or sparse, and the XML that names the labels.

Why a reader of our own: scipy's ``scipy.io.arff`` does not read sparse ARFF
(the ``{index value, ...}`` rows MULAN uses for text and Corel5k), and
liac-arff, which reads both, has had no release since 2020 and is not
actively maintained (its own maintainers say so in its issue tracker). What
MULAN needs is small: numeric and nominal attributes, quoted names with
escapes, ``?`` for missing, comments, and dense and sparse rows. That subset
is implemented here and tested against scipy on dense files
(``tests/learners/test_arff.py``).

Values follow Weka's own internal coding, which is also what sparse ARFF
means by an omitted entry: a numeric attribute holds its number, a nominal
attribute the index of its value in the declared list (so an omitted nominal
entry is its first declared value, and ``{0,1}`` reads as 0/1), and ``?`` is
NaN.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

NUMERIC_TYPES = ("numeric", "real", "integer")
# one value of a comma-separated list: single- or double-quoted with backslash escapes, or bare
_TOKEN = re.compile(r"""\s*('(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*"|[^,'"]*?)\s*(?:,|$)""")
_ESCAPE = re.compile(r"\\(.)")


@dataclass(frozen=True)
class Arff:
    """An ARFF file's contents: attribute names and types, and the data coded as floats.

    Attributes
    ----------
    relation : the ``@relation`` name.
    names : attribute names in file order.
    nominal : per attribute, the declared values of a nominal attribute, or None for a numeric one.
    data : (n, n_attributes) floats, an ndarray for a dense file, a CSR matrix when any row is sparse.
    """

    relation: str
    names: list[str]
    nominal: list[tuple[str, ...] | None]
    data: np.ndarray | sp.csr_matrix


@dataclass(frozen=True)
class MultiLabelData:
    """Features X, a 0/1 label matrix Y (NaN where a label is missing) and their names."""

    X: np.ndarray | sp.csr_matrix
    Y: np.ndarray
    feature_names: list[str]
    label_names: list[str]


def _unquote(token: str) -> str:
    if len(token) >= 2 and token[0] == token[-1] and token[0] in "'\"":
        return _ESCAPE.sub(r"\1", token[1:-1])
    return token


def split_values(text: str) -> list[str]:
    """Split a comma-separated ARFF list into unquoted values, respecting quotes and escapes."""
    if "'" not in text and '"' not in text:
        return [v.strip() for v in text.split(",")]
    values, position = [], 0
    while position < len(text):
        match = _TOKEN.match(text, position)
        if match is None or match.end() == position:
            raise ValueError(f"cannot parse ARFF values: {text[:80]!r}")
        values.append(_unquote(match.group(1)))
        position = match.end()
    if text.rstrip().endswith(","):
        values.append("")
    return values


def _parse_attribute(line: str) -> tuple[str, tuple[str, ...] | None]:
    """``@attribute name type`` → (name, declared nominal values or None for numeric)."""
    rest = line[len("@attribute") :].strip()
    if rest[:1] in ("'", '"'):
        quote, end = rest[0], 1
        while end < len(rest) and (rest[end] != quote or rest[end - 1] == "\\"):
            end += 1
        name, kind = _unquote(rest[: end + 1]), rest[end + 1 :].strip()
    else:
        name, _, kind = rest.partition(" ")
        kind = kind.strip()
        if "\t" in name:
            name, _, more = name.partition("\t")
            kind = (more + " " + kind).strip()
    if kind.startswith("{") and kind.endswith("}"):
        return name, tuple(split_values(kind[1:-1]))
    if kind.lower() in NUMERIC_TYPES:
        return name, None
    raise ValueError(f"attribute {name!r}: type {kind!r} is not supported (numeric or nominal only)")


def _converter(nominal: tuple[str, ...] | None):
    if nominal is None:
        return lambda v: np.nan if v == "?" else float(v)
    index = {value: float(k) for k, value in enumerate(nominal)}
    index["?"] = np.nan
    return index.__getitem__


def read_arff(path: str | Path) -> Arff:
    """Read a dense or sparse ARFF file (numeric and nominal attributes)."""
    relation, names, nominal = "", [], []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    start = len(lines)
    for number, raw in enumerate(lines):
        line = raw.strip()
        lower = line.lower()
        if lower.startswith("@relation"):
            relation = _unquote(line[len("@relation") :].strip())
        elif lower.startswith("@attribute"):
            name, values = _parse_attribute(line)
            names.append(name)
            nominal.append(values)
        elif lower.startswith("@data"):
            start = number + 1
            break
    convert = [_converter(values) for values in nominal]
    try:
        dense, rows, cols, vals = _read_rows(lines[start:], convert, len(names), path)
    except KeyError as undeclared:
        raise ValueError(f"{path}: nominal value {undeclared} is not among its attribute's declared values") from None
    return Arff(relation, names, nominal, _assemble(dense, rows, cols, vals, len(names)))


def _read_rows(lines: list[str], convert, width: int, path) -> tuple[list, list, list, list]:
    """Data lines → dense rows (None for a sparse row) and the (row, column, value) triplets of sparse rows."""
    dense: list[list | None] = []
    rows, cols, vals = [], [], []
    for raw in lines:
        line = raw.strip()
        if not line or line.startswith("%"):
            continue
        if line.startswith("{"):  # sparse: "{index value, ...}", every other entry 0
            body = line[1 : line.index("}")].strip()
            for entry in split_values(body) if body else []:
                column, value = entry.split(None, 1)
                j = int(column)
                rows.append(len(dense))
                cols.append(j)
                vals.append(convert[j](_unquote(value.strip())))
            dense.append(None)
        else:
            tokens = split_values(line)
            if len(tokens) != width:
                raise ValueError(f"{path}: a row has {len(tokens)} values for {width} attributes")
            dense.append([f(v) for f, v in zip(convert, tokens, strict=True)])
    return dense, rows, cols, vals


def _assemble(dense, rows, cols, vals, width: int) -> np.ndarray | sp.csr_matrix:
    """A dense array when every row was dense, else CSR (dense rows folded in as triplets)."""
    if all(row is not None for row in dense):
        return np.array(dense, dtype=np.float64).reshape(len(dense), width)
    for i, row in enumerate(dense):
        if row is not None:
            nonzero = [j for j, v in enumerate(row) if v != 0]
            rows.extend([i] * len(nonzero))
            cols.extend(nonzero)
            vals.extend(row[j] for j in nonzero)
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(dense), width), dtype=np.float64)


def mulan_labels(xml_path: str | Path) -> list[str]:
    """The label attribute names of a MULAN XML header (nested, hierarchical labels included)."""
    root = ET.parse(xml_path).getroot()
    return [el.attrib["name"] for el in root.iter() if el.tag.split("}")[-1] == "label"]


def load_mulan(arff_path: str | Path, xml_path: str | Path, ignore: Sequence[str] = ()) -> MultiLabelData:
    """Features and labels of a MULAN data set; the XML file says which attributes are labels.

    Labels must be nominal ``{0,1}``. Features: numeric attributes as they
    are, two-valued nominal ones as the 0/1 index of their value, nominal ones
    with more values one-hot (one column per value, NaN across the block when
    missing), since their codes have no order. ``ignore`` names attributes that
    are not features, such as a row identifier. X keeps the file's layout:
    sparse for a sparse file.
    """
    arff = read_arff(arff_path)
    labels = mulan_labels(xml_path)
    position = {name: j for j, name in enumerate(arff.names)}
    missing = [name for name in labels if name not in position]
    if missing:
        raise ValueError(f"labels {missing[:5]} of {xml_path} are not attributes of {arff_path}")
    data = arff.data if isinstance(arff.data, np.ndarray) else arff.data.tocsc()
    Y = np.column_stack([_label_column(data, position[name], arff.nominal[position[name]], name) for name in labels])
    skip = set(labels) | set(ignore)
    blocks, names = [], []
    for j, name in enumerate(arff.names):
        if name in skip:
            continue
        block, block_names = _feature_block(data[:, [j]], name, arff.nominal[j])
        blocks.append(block)
        names.extend(block_names)
    if sp.issparse(data):
        X = sp.hstack(blocks, format="csr") if blocks else sp.csr_matrix((data.shape[0], 0))
    else:
        X = np.hstack(blocks) if blocks else np.zeros((data.shape[0], 0))
    return MultiLabelData(X, Y.reshape(data.shape[0], len(labels)), names, labels)


def _dense_column(column) -> np.ndarray:
    return np.asarray(column.toarray() if sp.issparse(column) else column, dtype=np.float64).ravel()


def _label_column(data, j: int, nominal: tuple[str, ...] | None, name: str) -> np.ndarray:
    if nominal is None or not set(nominal) <= {"0", "1"}:
        raise ValueError(f"label {name!r} must be nominal {{0,1}}, got {nominal}")
    codes = _dense_column(data[:, [j]])
    value = np.array([float(v) for v in nominal])
    known = ~np.isnan(codes)
    return np.where(known, value[np.where(known, codes, 0).astype(int)], np.nan)


def _feature_block(column, name: str, nominal: tuple[str, ...] | None):
    if nominal is None or len(nominal) <= 2:
        return column, [name]
    codes = _dense_column(column)
    one_hot = (codes[:, None] == np.arange(len(nominal))[None, :]).astype(np.float64)
    one_hot[np.isnan(codes)] = np.nan
    block = sp.csr_matrix(one_hot) if sp.issparse(column) else one_hot
    return block, [f"{name}={value}" for value in nominal]
