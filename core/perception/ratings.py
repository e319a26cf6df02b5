"""Perceptual ratings: the raw surveys of Serrano et al. 2016 -> mean opinion scores, and a plain table format.

Two jobs:

1. :func:`mos_from_surveys` turns the study's raw survey files (``serrano2016/surveys/*.json``) into mean
   opinion scores (MOS) by the authors' own recipe, reproducing their 346 x 14 matrix (82 MERL + 264
   synthesized stimuli). :func:`compute_mos` also returns a :class:`MosReport` counting what each rule removed.
2. :class:`RatingsTable` with :func:`read_ratings_csv` / :func:`write_ratings_csv`: a plain CSV any other study
   can bring (see "Ratings CSV format" below).

Scores are MOS in [0, 1]: a 1..5 Likert rating ``r`` maps to ``(r - 1) / 4``, so 0 means "none, or very
little" and 1 means "a lot". Stimulus names are those of ``names.txt`` without ``.png``: ``NNN`` for the 306
synthesized stimuli, ``<merl-name>_5PCs`` for the 94 MERL materials.

Ratings CSV format (UTF-8, an optional byte-order mark is accepted)
-------------------------------------------------------------------
Line 1 may be the version line ``# perceptual-materials ratings v1``. A file without it is read as version 1,
so a CSV exported from a spreadsheet works as is. Any comment starting ``# perceptual-materials`` is taken as
a version line and must be exactly the one above, on line 1: a later version, or a typo, is refused rather than
misread. Further ``#`` lines may follow before the header: ``# provenance: <JSON object>`` carries
:attr:`RatingsTable.provenance`; any other comment is a free note and is ignored. Blank lines are
ignored everywhere. Then one of two layouts, told apart by the header:

- long: header ``stimulus,attribute,score``, one row per rated (stimulus, attribute) pair. An unrated pair is
  simply absent; it reads as NaN. This is the only way to say "unrated".
- wide: header ``stimulus,<attribute>,<attribute>,...``, one row per stimulus, every cell filled.

Attributes are the 14 keys of :data:`ATTRIBUTES`; a table may carry any subset, read back in paper order.
Stimuli keep the order of their first appearance. Loading refuses, with ``ValueError`` naming the file and
line numbers: a missing or unknown header, an unknown attribute, an empty or non-numeric or non-finite score,
a score outside [0, 1], a duplicate (stimulus, attribute) pair (long) or stimulus row (wide), an empty
stimulus name, and rows with a wrong number of fields.

Blender-independent: numpy only; never imports bpy.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..artifact import MissingFileError, NotAFileError, parse_json, read_regular_file, write_text_atomic
from ..errors import CoreError
from ..upstream.layout import SURVEYS
from .vocabulary import PAPER

__all__ = [
    "ATTRIBUTES",
    "ATTRIBUTE_LABELS",
    "ATTRIBUTE_TOOLTIPS",
    "CONTROL_ATTRIBUTES",
    "CONTROL_IMAGE",
    "FORMAT_VERSION",
    "MAX_CONFUSING_ATTRIBUTES",
    "MERL_SUFFIX",
    "MIN_RATINGS",
    "CONFUSING_IQR",
    "CONTROL_FAIL_RATINGS",
    "N_RATED_ENTRIES",
    "N_SURVEY_ENTRIES",
    "OUTLIER_K",
    "VERSION_LINE",
    "MosReport",
    "RatingsError",
    "RatingsTable",
    "attribute_correlation",
    "compute_mos",
    "is_merl",
    "mos_from_surveys",
    "read_ratings_csv",
    "write_ratings_csv",
]

# ---------------------------------------------------------------------------------------------------------------
# Errors and limits


class RatingsError(CoreError, ValueError):
    """A ratings CSV, a survey file or a study folder is malformed; the message names the file and the problem."""


#: Upper bounds on what the readers accept, in bytes: the study's CSV is ~100 kB and a survey ~3 kB.
MAX_CSV_BYTES = 64 << 20
MAX_SURVEY_BYTES = 1 << 20
MAX_LIST_BYTES = 4 << 20  # names.txt, attributes.txt


def _read_text(path: Path, what: str, max_bytes: int) -> str:
    """UTF-8 text (a byte-order mark allowed) of the regular file ``path``; :class:`RatingsError` otherwise."""
    data = read_regular_file(path, what, max_bytes, error=RatingsError)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RatingsError(f"{path}: not UTF-8 text (byte {exc.start}); expected {what}") from None


# ---------------------------------------------------------------------------------------------------------------
# Attributes

#: The 14 attribute keys, in the paper's order (that of ``serrano2016/attributes.txt``). The attributes'
#: labels, groups and descriptions are data: :data:`.vocabulary.PAPER`, which these three views read.
ATTRIBUTES: tuple[str, ...] = PAPER.names

#: Human-readable name of each attribute key, as the paper writes it.
ATTRIBUTE_LABELS: dict[str, str] = {a.name: a.label for a in PAPER}

#: One sentence per attribute telling a user what raising it does to a material's look.
ATTRIBUTE_TOOLTIPS: dict[str, str] = {a.name: a.description for a in PAPER}

#: MERL stimuli are named ``<merl-name>_5PCs`` (rendered from their first five principal components).
MERL_SUFFIX = "_5PCs"


def is_merl(stimulus: str) -> bool:
    """True for a MERL stimulus (``alum-bronze_5PCs``), False for a synthesized one (``001``)."""
    return stimulus.endswith(MERL_SUFFIX)


# ---------------------------------------------------------------------------------------------------------------
# The table


@dataclass(frozen=True, eq=False)
class RatingsTable:
    """Mean opinion scores of stimuli on perceptual attributes.

    - ``stimuli``: unique, non-empty names (no surrounding whitespace, no line breaks).
    - ``attributes``: unique keys from :data:`ATTRIBUTES` (any subset, any order; the CSV reader returns
      paper order).
    - ``scores``: float64 array (n_stimuli, n_attributes), MOS in [0, 1]. NaN marks an unrated pair; it can only
      come from imported data (a long CSV that omits the pair) — :func:`mos_from_surveys` never produces NaN.
      Stored as a read-only copy.
    - ``provenance``: JSON-compatible dict saying where the scores come from (written to and read from CSV).

    Equality is not defined (``==`` is identity): compare the fields, e.g. with ``np.array_equal``.
    """

    stimuli: tuple[str, ...]
    attributes: tuple[str, ...]
    scores: np.ndarray
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        stimuli = tuple(self.stimuli)
        attributes = tuple(self.attributes)
        for s in stimuli:
            if not isinstance(s, str) or not s or s != s.strip() or "\n" in s or "\r" in s:
                raise ValueError(f"stimulus name {s!r} must be a non-empty string without surrounding whitespace "
                                 "or line breaks")
        if len(set(stimuli)) != len(stimuli):
            raise ValueError(f"duplicate stimulus names: {sorted(_duplicates(stimuli))}")
        unknown = [a for a in attributes if a not in ATTRIBUTES]
        if unknown:
            raise ValueError(f"unknown attributes {unknown}; known are {list(ATTRIBUTES)}")
        if len(set(attributes)) != len(attributes):
            raise ValueError(f"duplicate attributes: {sorted(_duplicates(attributes))}")
        scores = np.array(self.scores, dtype=np.float64)  # always a private copy
        if scores.shape != (len(stimuli), len(attributes)):
            raise ValueError(f"scores must have shape (n_stimuli, n_attributes) = ({len(stimuli)}, "
                             f"{len(attributes)}), got {scores.shape}")
        rated = scores[~np.isnan(scores)]
        if np.any(~np.isfinite(rated)) or np.any((rated < 0) | (rated > 1)):
            raise ValueError("scores must lie in [0, 1] (NaN for an unrated pair)")
        if not isinstance(self.provenance, Mapping):
            raise ValueError(f"provenance must be a mapping, got {type(self.provenance).__name__}")
        scores.setflags(write=False)
        object.__setattr__(self, "stimuli", stimuli)
        object.__setattr__(self, "attributes", attributes)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "provenance", dict(self.provenance))

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_stimuli, n_attributes)``."""
        return self.scores.shape

    def __len__(self) -> int:
        return len(self.stimuli)

    @property
    def complete(self) -> bool:
        """True when every (stimulus, attribute) pair is rated (no NaN)."""
        return not np.isnan(self.scores).any()

    def column(self, attribute: str) -> np.ndarray:
        """Scores of all stimuli on one attribute key, (n_stimuli,), in :attr:`stimuli` order (read-only)."""
        if attribute not in self.attributes:
            raise KeyError(f"attribute {attribute!r} is not in this table; it has {list(self.attributes)}")
        return self.scores[:, self.attributes.index(attribute)]

    def row(self, stimulus: str) -> np.ndarray:
        """Scores of one stimulus on all attributes, (n_attributes,), in :attr:`attributes` order (read-only)."""
        return self.scores[self.index(stimulus)]

    def index(self, stimulus: str) -> int:
        """Row index of a stimulus; ``KeyError`` if it is not in the table."""
        try:
            return self.stimuli.index(stimulus)
        except ValueError:
            raise KeyError(f"stimulus {stimulus!r} is not in this table") from None

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{stimulus: {attribute: score}}``, leaving out unrated pairs."""
        return {s: {a: float(v) for a, v in zip(self.attributes, row) if not math.isnan(v)}
                for s, row in zip(self.stimuli, self.scores)}

    def subset(self, stimuli: Iterable[str] | None = None, attributes: Iterable[str] | None = None) -> RatingsTable:
        """A new table with only the given stimuli and/or attributes, in the order given (None keeps all).

        Raises ``KeyError`` naming any stimulus or attribute that is not in this table. Provenance is kept.
        """
        stimuli = self.stimuli if stimuli is None else tuple(stimuli)
        attributes = self.attributes if attributes is None else tuple(attributes)
        missing_s = [s for s in stimuli if s not in self.stimuli]
        missing_a = [a for a in attributes if a not in self.attributes]
        if missing_s or missing_a:
            raise KeyError(f"not in this table: stimuli {missing_s[:10]}, attributes {missing_a}")
        rows = [self.stimuli.index(s) for s in stimuli]
        cols = [self.attributes.index(a) for a in attributes]
        return RatingsTable(stimuli, attributes, self.scores[np.ix_(rows, cols)], self.provenance)


def _duplicates(items: Sequence[str]) -> set[str]:
    seen: set[str] = set()
    return {x for x in items if x in seen or seen.add(x)}


def attribute_correlation(table: RatingsTable) -> np.ndarray:
    """Pearson correlation between attributes over stimuli, (n_attributes, n_attributes), in table order.

    With the full survey MOS table this is the paper's Fig. 8. Each entry uses the stimuli that rated both
    attributes (pairwise-complete, for imported tables with NaN); an attribute that is constant over those
    stimuli, or fewer than two shared stimuli, gives NaN for that entry. The diagonal is 1 where defined.
    """
    x = table.scores
    n = x.shape[1]
    if not np.isnan(x).any():
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.corrcoef(x, rowvar=False).reshape(n, n)
    out = np.full((n, n), np.nan)
    for i in range(n):
        for j in range(i, n):
            both = ~np.isnan(x[:, i]) & ~np.isnan(x[:, j])
            if both.sum() < 2:
                continue
            a, b = x[both, i] - x[both, i].mean(), x[both, j] - x[both, j].mean()
            denom = math.sqrt(float((a * a).sum() * (b * b).sum()))
            if denom > 0:
                out[i, j] = out[j, i] = float((a * b).sum()) / denom
    return out


# ---------------------------------------------------------------------------------------------------------------
# Ratings CSV

FORMAT_VERSION = 1
_FORMAT_TAG = "# perceptual-materials"  # a comment starting so is a version line, checked strictly
VERSION_LINE = f"{_FORMAT_TAG} ratings v{FORMAT_VERSION}"
_PROVENANCE_PREFIX = "# provenance:"
_LONG_HEADER = ("stimulus", "attribute", "score")
_MAX_REPORTED = 10  # problems listed in one error message; the rest are counted


def _json_default(value):
    # Provenance often holds numpy scalars (counts); store them as plain JSON numbers.
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set, frozenset)):
        return list(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"provenance value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def _format_score(x: float) -> str:
    # repr gives the shortest text that reads back to the same float: CSV round trips are exact.
    return repr(float(x))


def write_ratings_csv(path: str | os.PathLike, table: RatingsTable, *, layout: str = "long") -> None:
    """Write ``table`` as a ratings CSV (format in the module docstring), atomically.

    ``layout``: ``"long"`` (``stimulus,attribute,score``, one row per rated pair; unrated pairs are left out)
    or ``"wide"`` (``stimulus`` then one column per attribute; refused with ``ValueError`` for a table with
    unrated pairs, since an empty cell is not a valid wide value). Always writes the version line and, when
    the table has provenance, a ``# provenance:`` line. Scores are written exactly (shortest round-trip text).
    """
    if layout not in ("long", "wide"):
        raise ValueError(f"layout must be 'long' or 'wide', got {layout!r}")
    if layout == "wide" and not table.complete:
        raise ValueError("the table has unrated (NaN) pairs, which the wide layout cannot hold; use layout='long'")
    buf = io.StringIO()
    buf.write(VERSION_LINE + "\n")
    if table.provenance:
        buf.write(f"{_PROVENANCE_PREFIX} {json.dumps(table.provenance, sort_keys=True, default=_json_default)}\n")
    writer = csv.writer(buf, lineterminator="\n")
    if layout == "long":
        writer.writerow(_LONG_HEADER)
        for s, row in zip(table.stimuli, table.scores):
            for a, v in zip(table.attributes, row):
                if not math.isnan(v):
                    writer.writerow((s, a, _format_score(v)))
    else:
        writer.writerow(("stimulus", *table.attributes))
        for s, row in zip(table.stimuli, table.scores):
            writer.writerow((s, *(_format_score(v) for v in row)))
    write_text_atomic(path, buf.getvalue())


class _Problems:
    """Collects validation problems with their line numbers, so one error can list all of them."""

    def __init__(self, path: Path):
        self.path, self.items = path, []

    def add(self, line: int, message: str) -> None:
        self.items.append(f"line {line}: {message}")

    def raise_if_any(self) -> None:
        if not self.items:
            return
        shown = "; ".join(self.items[:_MAX_REPORTED])
        more = f"; and {len(self.items) - _MAX_REPORTED} more problem(s)" if len(self.items) > _MAX_REPORTED else ""
        raise RatingsError(f"{self.path}: not a valid ratings CSV: {shown}{more}")


def _parse_score(text: str, line: int, problems: _Problems) -> float | None:
    if text == "":
        problems.add(line, "missing score")
        return None
    try:
        value = float(text)
    except ValueError:
        problems.add(line, f"score {text[:40]!r} is not a number")
        return None
    if not math.isfinite(value):
        # NaN is not a way to say "unrated": leave the row out instead (long layout).
        problems.add(line, f"score {text[:40]!r} is not finite; leave an unrated pair out of a long CSV instead")
        return None
    if not 0.0 <= value <= 1.0:
        problems.add(line, f"score {value!r} is outside [0, 1] (scores are MOS, (rating - 1) / 4)")
        return None
    return value


def _parse_long(body, problems: _Problems) -> tuple[dict[tuple[str, str], float], dict[str, None]]:
    """Rows of a long CSV -> ``({(stimulus, attribute): score}, stimuli in order of first appearance)``."""
    values: dict[tuple[str, str], float] = {}
    order: dict[str, None] = {}
    first_line: dict[tuple[str, str], int] = {}
    for ln, row in body:
        if len(row) != 3:
            problems.add(ln, f"expected 3 fields (stimulus,attribute,score), got {len(row)}")
            continue
        stimulus, attribute, text = row
        if not stimulus:
            problems.add(ln, "missing stimulus name")
            continue
        if attribute not in ATTRIBUTES:
            problems.add(ln, f"unknown attribute {attribute[:40]!r}" if attribute else "missing attribute")
            continue
        if (stimulus, attribute) in first_line:
            problems.add(ln, f"duplicate rating of ({stimulus}, {attribute}), first given on line "
                             f"{first_line[stimulus, attribute]}")
            continue
        first_line[stimulus, attribute] = ln
        order.setdefault(stimulus)
        value = _parse_score(text, ln, problems)
        if value is not None:
            values[stimulus, attribute] = value
    return values, order


def _parse_wide(header: list[str], header_line: int, body, problems: _Problems
                ) -> tuple[dict[tuple[str, str], float], dict[str, None]]:
    """Rows of a wide CSV -> ``({(stimulus, attribute): score}, stimuli in order of appearance)``."""
    columns = header[1:]
    for col in sorted(_duplicates(columns)):
        problems.add(header_line, f"attribute {col!r} appears more than once in the header")
    for col in columns:
        if col not in ATTRIBUTES:
            problems.add(header_line, f"unknown attribute {col[:40]!r}" if col else "empty column name")
    if not columns:
        problems.add(header_line, "no attribute columns")
    problems.raise_if_any()  # with a bad header, every row's problems would be noise
    values: dict[tuple[str, str], float] = {}
    first_row: dict[str, int] = {}
    for ln, row in body:
        if len(row) != len(header):
            problems.add(ln, f"expected {len(header)} fields, got {len(row)}")
            continue
        stimulus = row[0]
        if not stimulus:
            problems.add(ln, "missing stimulus name")
            continue
        if stimulus in first_row:
            problems.add(ln, f"duplicate row for stimulus {stimulus!r}, first given on line {first_row[stimulus]}")
            continue
        first_row[stimulus] = ln
        for attribute, text in zip(columns, row[1:]):
            value = _parse_score(text, ln, problems)
            if value is not None:
                values[stimulus, attribute] = value
    return values, dict.fromkeys(first_row)


def read_ratings_csv(path: str | os.PathLike) -> RatingsTable:
    """Read a ratings CSV (long or wide layout, see the module docstring) into a :class:`RatingsTable`.

    Attributes come back in paper order, stimuli in order of first appearance. ``provenance`` is the file's
    ``# provenance:`` object, or ``{"source_file": <path>}`` when the file has none. Raises ``ValueError``
    naming the file and the line numbers of every problem found (up to 10 listed), ``OSError`` if unreadable.
    """
    path = Path(path)
    text = _read_text(path, "a ratings CSV", MAX_CSV_BYTES)
    problems = _Problems(path)
    lines = text.splitlines()
    provenance: dict | None = None
    n = 0
    # Comment and blank lines before the header: the version line (first line only), provenance, free notes.
    while n < len(lines) and (lines[n].startswith("#") or not lines[n].strip()):
        stripped = lines[n].strip()
        if stripped.startswith(_FORMAT_TAG):
            if n != 0 or stripped != VERSION_LINE:
                raise RatingsError(f"{path}: line {n + 1}: {stripped[:80]!r} is not a version this code reads; "
                                 f"expected {VERSION_LINE!r} as the first line (or no version line)")
        elif stripped.startswith(_PROVENANCE_PREFIX):
            provenance = parse_json(stripped[len(_PROVENANCE_PREFIX):], f"{path}: line {n + 1}",
                                    "a '# provenance: {...}' JSON object", RatingsError)
            if not isinstance(provenance, dict):
                raise RatingsError(f"{path}: line {n + 1}: provenance must be a JSON object")
        n += 1
    if n == len(lines):
        raise RatingsError(f"{path}: no header line; expected 'stimulus,attribute,score' or 'stimulus,<attributes>'")
    header_line = n + 1
    reader = csv.reader(lines[n:])
    # reader.line_num counts physical lines, so numbers stay right even past a quoted line break.
    try:
        rows = [(n + reader.line_num, row) for row in reader]
    except csv.Error as exc:  # a field over csv's size limit, a quote left open at the end
        raise RatingsError(f"{path}: line {n + reader.line_num}: not CSV ({exc})") from None
    header = [h.strip() for h in rows[0][1]]
    body = [(ln, [f.strip() for f in row]) for ln, row in rows[1:] if any(f.strip() for f in row)]
    long = tuple(header) == _LONG_HEADER
    if not header or header[0] != "stimulus":
        raise RatingsError(f"{path}: line {header_line}: header {','.join(header)[:80]!r} must be "
                         "'stimulus,attribute,score' (long) or 'stimulus,<attribute>,...' (wide)")

    if long:
        values, order = _parse_long(body, problems)
    else:
        values, order = _parse_wide(header, header_line, body, problems)
    if not body:
        problems.add(header_line, "the header is followed by no ratings")
    problems.raise_if_any()

    stimuli = tuple(order)
    rated = {a for _, a in values}
    attributes = tuple(a for a in ATTRIBUTES if a in rated)  # paper order
    scores = np.full((len(stimuli), len(attributes)), np.nan)
    row_of = {s: i for i, s in enumerate(stimuli)}
    col_of = {a: j for j, a in enumerate(attributes)}
    for (s, a), v in values.items():
        scores[row_of[s], col_of[a]] = v
    try:
        return RatingsTable(stimuli, attributes, scores,
                            provenance if provenance is not None else {"source_file": str(path)})
    except ValueError as exc:  # e.g. a stimulus name with a line break inside quotes
        raise RatingsError(f"{path}: {' '.join(str(exc).split())[:300]}") from None


# ---------------------------------------------------------------------------------------------------------------
# Raw surveys -> MOS (Serrano et al. 2016, the authors' analysis script reproduced rule by rule)

#: The control stimulus shown to every participant: a MERL fabric, so neither glossy, metallic nor sharply
#: reflecting. Rating any of those 4 or 5 on it marks an inattentive participant.
CONTROL_IMAGE = "blue-fabric_5PCs.png"
# The authors' script also meant to test the strength of reflections, but read the metallic answer in its
# place, so refstrng is effectively unchecked. Checking it too would keep 339 stimuli, not the published 346.
CONTROL_ATTRIBUTES = ("glossy", "metallic", "refsharp")
CONTROL_FAIL_RATINGS = (4, 5)
#: Each survey holds 13 entries: 11 rated images, then ``{"token": ...}`` and ``{"listID": ...}``.
N_SURVEY_ENTRIES = 13
N_RATED_ENTRIES = 11
MIN_RATINGS = 5
CONFUSING_IQR = 3.0           # an attribute "confuses" raters of a stimulus when its IQR is >= this
MAX_CONFUSING_ATTRIBUTES = 4  # a stimulus is dropped when more attributes than this confuse its raters
OUTLIER_K = 1.5               # Tukey fences
_RATING_VALUES = {"1": 1, "2": 2, "3": 3, "4": 4, "5": 5}


@dataclass(frozen=True)
class MosReport:
    """What :func:`compute_mos` read and what each rule removed, in the order the rules apply.

    Participants are survey files. Stimulus names are without ``.png``. ``ratings_*`` count single
    (presentation, attribute) ratings of the kept stimuli.
    """

    survey_files: int                      # *.json files read
    ignored_files: tuple[str, ...]         # other files in the folder (token_count.m, tokens.xls)
    empty_surveys: tuple[str, ...]         # JSON null: a participant who submitted nothing
    incomplete_surveys: tuple[str, ...]    # fewer than the 13 entries of a finished survey
    participants: int                      # complete surveys
    participants_dropped_control: tuple[str, ...]  # failed the control image
    participants_kept: int
    repeated_presentations: int            # an image shown twice to one participant (both count)
    stimuli_rated: int                     # distinct stimuli rated by kept participants
    stimuli_dropped_few_ratings: tuple[str, ...]   # fewer than 5 ratings (incl. never rated, names.txt known)
    stimuli_dropped_confusing: tuple[str, ...]     # IQR >= 3 on more than 4 attributes
    stimuli_kept: int
    merl_kept: int
    synthesized_kept: int
    ratings_used: int
    ratings_discarded_outliers: int

    def counts(self) -> dict[str, int]:
        """The report as plain counts (JSON-compatible), e.g. for a table's provenance."""
        return {k: (len(v) if isinstance(v, tuple) else int(v)) for k, v in vars(self).items()}

    def summary(self) -> str:
        """Multi-line, human-readable account of each filtering step."""
        c = self.counts()
        return "\n".join([
            f"surveys: {c['survey_files']} JSON files ({c['ignored_files']} other files ignored), "
            f"{c['empty_surveys']} empty, {c['incomplete_surveys']} incomplete",
            f"participants: {c['participants']}, dropped by the control image {c['participants_dropped_control']}, "
            f"kept {c['participants_kept']} ({c['repeated_presentations']} repeated presentations counted)",
            f"stimuli: {c['stimuli_rated']} rated, dropped for fewer than {MIN_RATINGS} ratings "
            f"{c['stimuli_dropped_few_ratings']}, dropped for IQR >= {CONFUSING_IQR:g} on more than "
            f"{MAX_CONFUSING_ATTRIBUTES} attributes {c['stimuli_dropped_confusing']}",
            f"kept {c['stimuli_kept']} stimuli ({c['merl_kept']} MERL, {c['synthesized_kept']} synthesized); "
            f"{c['ratings_discarded_outliers']} of {c['ratings_used']} ratings discarded as outliers",
        ])


def _read_lines(path: Path) -> list[str]:
    return [line.strip() for line in _read_text(path, "a text file of one name per line", MAX_LIST_BYTES).splitlines()
            if line.strip()]


def _resolve_survey_dir(survey_dir: str | os.PathLike) -> Path:
    folder = Path(survey_dir).expanduser()
    if not folder.is_dir():
        if folder.exists():
            raise NotAFileError(f"{folder}: is not a folder; expected the folder of survey (*.json) files")
        raise MissingFileError(f"{folder}: no such folder of surveys")
    # Accept the dataset folder too (serrano2016/), which holds surveys/ beside names.txt and attributes.txt
    # (and the store's hidden stamp, .verified.json, once the data were verified).
    if not _survey_files(folder) and (folder / SURVEYS).is_dir():
        folder = folder / SURVEYS
    return folder


def _survey_files(folder: Path) -> list[Path]:
    """The survey files of ``folder`` in name order: its visible ``*.json`` files (a hidden one such as the
    data store's ``.verified.json`` stamp is not a survey)."""
    return sorted(p for p in folder.iterdir()
                  if p.suffix.lower() == ".json" and not p.name.startswith(".") and p.is_file())


def _answer(value, where: str) -> int:
    # The web form stored ratings as the strings "1".."5"; accept the plain integers too.
    if isinstance(value, str) and value.strip() in _RATING_VALUES:
        return _RATING_VALUES[value.strip()]
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 5:
        return value
    shown = repr(value)[:40] if isinstance(value, (str, int, float)) else f"a JSON {type(value).__name__}"
    raise RatingsError(f"{where}: rating {shown} is not one of 1..5")


def _load_survey(path: Path, attributes: Sequence[str]) -> list[tuple[str, list[int]]] | str:
    """The 11 rated entries of one survey as ``(image, ratings)``, or ``"empty"`` / ``"incomplete"``.

    Raises ``ValueError`` (naming the file and entry) for a survey that is complete but malformed.
    """
    data = parse_json(read_regular_file(path, "a survey (JSON)", MAX_SURVEY_BYTES, error=RatingsError), path,
                      "a readable survey JSON file", RatingsError)
    # The authors' script skips files holding just `null` (the server stored one per abandoned session).
    if data is None:
        return "empty"
    if not isinstance(data, dict):
        raise RatingsError(f"{path}: a survey must be a JSON object mapping '1'..'13' to entries")
    # The authors' script skips surveys with fewer than 13 entries: the token (entry 12) is only issued when
    # a participant finishes, so a shorter survey is an abandoned one. Entries are looked up by key, not by
    # position in the file, so a reordered object reads the same.
    if any(str(k) not in data for k in range(1, N_SURVEY_ENTRIES + 1)):
        return "incomplete"
    entries = []
    # Only entries 1..11 are rated images; 12 and 13 (token, listID) are never counted, whatever they hold.
    for k in range(1, N_RATED_ENTRIES + 1):
        where = f"{path}: entry {k}"
        entry = data[str(k)]
        if not isinstance(entry, dict) or not isinstance(entry.get("image"), str):
            got = f"a JSON {type(entry).__name__}" if not isinstance(entry, dict) else "no 'image' string"
            raise RatingsError(f"{where}: expected {{'image': name, 'answers': {{...}}}}, got {got}")
        answers = entry.get("answers")
        if not isinstance(answers, dict):
            raise RatingsError(f"{where}: 'answers' must be an object of attribute ratings")
        missing = [a for a in attributes if a not in answers]
        if missing:
            # A complete survey with a missing answer is not something the authors' data holds; guessing a
            # value (or dropping the entry) would change the MOS silently, so refuse.
            raise RatingsError(f"{where}: no rating for {missing}")
        entries.append((entry["image"].strip(), [_answer(answers[a], f"{where}: {a}") for a in attributes]))
    return entries


def _quartiles(values: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """First and third quartiles along ``axis`` as MATLAB's ``prctile`` computes them, ignoring NaN.

    MATLAB places the i-th of n sorted values at percentile 100 (i - 0.5) / n and interpolates linearly
    between them (clamping outside), which is numpy's ``method="hazen"``; numpy's default ("linear") gives
    other quartiles on the small samples here (5-10 ratings) and changes which stimuli are dropped.
    """
    q1, q3 = np.nanpercentile(values, [25, 75], axis=axis, method="hazen")
    return q1, q3


def _stimulus_name(image: str) -> str:
    return image[: -len(".png")] if image.lower().endswith(".png") else image


def compute_mos(
    survey_dir: str | os.PathLike,
    attributes: Sequence[str] | None = None,
    names: Sequence[str] | str | os.PathLike | None = None,
) -> tuple[RatingsTable, MosReport]:
    """Mean opinion scores from the raw survey files, plus a report of what each rule removed.

    ``survey_dir``: the ``surveys`` folder (or the ``serrano2016`` folder holding it). ``attributes``: the
    survey's attribute keys in order (default: ``attributes.txt`` beside the surveys folder, else
    :data:`ATTRIBUTES`); they must be known keys and include the control attributes. ``names``: the stimulus
    list, as names (with or without ``.png``) or a path to a ``names.txt`` (default: ``names.txt`` beside the
    surveys folder, else the sorted rated images); it fixes the row order, and a rated image not in it is an
    error.

    Rules, in the authors' order (each decision pinned by tests; see NOTES.md section 6):

    1. Read every visible ``*.json`` file in name order; other files (and hidden ones) are ignored. A file
       holding ``null`` (empty) or fewer than 13 entries (abandoned) is skipped; a complete but malformed one
       raises ``ValueError``.
    2. Count only entries 1..11 of a survey (12 and 13 are the token and the list id).
    3. Drop a participant whose rating of the control image ``blue-fabric_5PCs.png`` is 4 or 5 on glossy,
       metallic or refsharp, on any of its presentations within entries 1..11.
    4. Gather the kept participants' ratings per stimulus. An image shown twice to one participant (the
       control image, in 10 surveys) contributes both presentations, as in the authors' script.
    5. Drop a stimulus with fewer than 5 ratings (counted after step 3), then one whose interquartile range is
       >= 3 on more than 4 attributes (quartiles of the raw ratings, before any outlier is discarded).
    6. Per stimulus and attribute, discard ratings outside [Q1 - 1.5 IQR, Q3 + 1.5 IQR] (fences inclusive) and
       take MOS = (mean - 1) / 4, in [0, 1].

    Percentiles are MATLAB's ``prctile`` (numpy ``method="hazen"``). On the published data this gives 346
    stimuli (82 MERL, 264 synthesized) x 14 attributes.
    """
    folder = _resolve_survey_dir(survey_dir)
    dataset = folder.parent
    if attributes is None:
        attributes = _read_lines(dataset / "attributes.txt") if (dataset / "attributes.txt").exists() else ATTRIBUTES
    attributes = tuple(attributes)
    unknown = [a for a in attributes if a not in ATTRIBUTES]
    if unknown or len(set(attributes)) != len(attributes):
        raise RatingsError(f"attributes {list(attributes)[:20]} must be distinct keys from {list(ATTRIBUTES)}")
    absent = [a for a in CONTROL_ATTRIBUTES if a not in attributes]
    if absent:
        raise RatingsError(f"attributes {list(attributes)[:20]} lack {absent}, which the control-image check needs")
    if names is None and (dataset / "names.txt").exists():  # a folder or FIFO there is refused
        names = dataset / "names.txt"
    listed = "the stimulus list given"
    if isinstance(names, (str, os.PathLike)):
        listed = f"the stimulus list {names}"
        names = _read_lines(Path(names))
    known = None if names is None else tuple(dict.fromkeys(_stimulus_name(n) for n in names))

    # Steps 1-3: read, keep the first 11 entries, screen by the control image.
    survey_paths = _survey_files(folder)
    if not survey_paths:
        raise RatingsError(f"{folder}: no survey files (*.json)")
    ignored = tuple(p.name for p in sorted(folder.iterdir()) if p.is_file() and p not in survey_paths)
    empty, incomplete, dropped, kept = [], [], [], []
    control_cols = [attributes.index(a) for a in CONTROL_ATTRIBUTES]
    for path in survey_paths:
        survey = _load_survey(path, attributes)
        if survey == "empty":
            empty.append(path.name)
            continue
        if survey == "incomplete":
            incomplete.append(path.name)
            continue
        failed = any(image == CONTROL_IMAGE and any(ratings[c] in CONTROL_FAIL_RATINGS for c in control_cols)
                     for image, ratings in survey)
        (dropped if failed else kept).append((path.name, survey))

    if not kept:
        raise RatingsError(f"{folder}: no participant is left to compute scores from ({len(dropped)} dropped by the "
                           f"control image, {len(empty)} empty and {len(incomplete)} incomplete surveys)")

    # Step 4: one flat array of every kept rating: ratings (n, n_attributes), stimulus index (n,).
    images = [_stimulus_name(image) for _, survey in kept for image, _ in survey]
    if known is not None:
        strangers = sorted(set(images) - set(known))
        if strangers:
            raise RatingsError(f"{folder}: {len(strangers)} rated images are not in {listed} ({len(known)} names), "
                               f"e.g. {strangers[:5]}; give the list of every stimulus shown")
        stimuli = known
    else:
        stimuli = tuple(sorted(set(images)))
    row_of = {s: i for i, s in enumerate(stimuli)}
    stim_idx = np.array([row_of[s] for s in images], dtype=np.int64)
    ratings = np.array([r for _, survey in kept for _, r in survey], dtype=np.float64).reshape(-1, len(attributes))
    repeated = sum(len(survey) - len({image for image, _ in survey}) for _, survey in kept)

    # Pad into (n_stimuli, max_ratings, n_attributes) with NaN so the per-stimulus statistics are one call each.
    n_ratings = np.bincount(stim_idx, minlength=len(stimuli))
    slot = np.zeros_like(stim_idx)
    order = np.argsort(stim_idx, kind="stable")
    starts = np.concatenate(([0], np.cumsum(n_ratings)[:-1]))
    slot[order] = np.arange(len(stim_idx)) - np.repeat(starts, n_ratings)
    cube = np.full((len(stimuli), max(int(n_ratings.max(initial=0)), 1), len(attributes)), np.nan)
    cube[stim_idx, slot] = ratings

    # Step 5: stimulus filters. Quartiles only where there are enough ratings (avoids all-NaN warnings).
    few = n_ratings < MIN_RATINGS
    if few.all():
        raise RatingsError(f"{folder}: no stimulus has the {MIN_RATINGS} ratings needed for a score "
                           f"({len(kept)} participants kept); add more complete surveys")
    q1 = np.full((len(stimuli), len(attributes)), np.nan)
    q3 = q1.copy()
    q1[~few], q3[~few] = _quartiles(cube[~few], axis=1)
    iqr = q3 - q1
    confusing = ~few & ((iqr >= CONFUSING_IQR).sum(axis=1) > MAX_CONFUSING_ATTRIBUTES)
    keep = ~few & ~confusing

    # Step 6: Tukey fences. Its order relative to step 5 cannot matter: an attribute with IQR >= 3 has fences
    # beyond 1..5 and loses no rating, and step 5 uses the quartiles of the raw ratings (as the authors did).
    # Per stimulus and attribute, the MOS is the mean of the ratings inside the fences (NaN padding is outside).
    lo = (q1 - OUTLIER_K * iqr)[:, None, :]
    hi = (q3 + OUTLIER_K * iqr)[:, None, :]
    inside = (cube >= lo) & (cube <= hi)
    counted = ~np.isnan(cube)
    kept_cube, kept_inside = cube[keep], inside[keep]
    mean = np.where(kept_inside, kept_cube, 0.0).sum(axis=1) / kept_inside.sum(axis=1)
    mos = (mean - 1.0) / 4.0

    kept_names = tuple(s for s, k in zip(stimuli, keep) if k)
    report = MosReport(
        survey_files=len(survey_paths),
        ignored_files=ignored,
        empty_surveys=tuple(empty),
        incomplete_surveys=tuple(incomplete),
        participants=len(kept) + len(dropped),
        participants_dropped_control=tuple(name for name, _ in dropped),
        participants_kept=len(kept),
        repeated_presentations=repeated,
        stimuli_rated=int((n_ratings > 0).sum()),
        stimuli_dropped_few_ratings=tuple(s for s, f in zip(stimuli, few) if f),
        stimuli_dropped_confusing=tuple(s for s, c in zip(stimuli, confusing) if c),
        stimuli_kept=len(kept_names),
        merl_kept=sum(map(is_merl, kept_names)),
        synthesized_kept=sum(not is_merl(s) for s in kept_names),
        ratings_used=int(counted[keep].sum()),
        ratings_discarded_outliers=int((counted[keep] & ~inside[keep]).sum()),
    )
    provenance = {
        "source": "Serrano et al. 2016 raw surveys",
        "survey_dir": str(folder),
        "recipe": "serrano2016-mos (core.perception.ratings.compute_mos)",
        "counts": report.counts(),
    }
    return RatingsTable(kept_names, attributes, mos, provenance), report


def mos_from_surveys(survey_dir: str | os.PathLike, attributes: Sequence[str] | None = None,
                     names: Sequence[str] | str | os.PathLike | None = None) -> RatingsTable:
    """Mean opinion scores from the raw survey files, as a :class:`RatingsTable` (rows in ``names.txt`` order).

    Same arguments and rules as :func:`compute_mos`; the report's counts are in ``provenance["counts"]``.
    """
    return compute_mos(survey_dir, attributes, names)[0]
