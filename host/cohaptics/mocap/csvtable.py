"""The small CSV reading shared by calibration pairs and pose recordings:
``#`` comment and blank lines skipped, a header row, a fixed field count,
and one-line errors naming the file and line."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterator, List, Sequence, TextIO, Tuple, Type

Row = Tuple[int, List[str]]  # (1-based line number, fields)


MAX_LINE_CHARS = 64 * 1024  # a row of numbers is < 200 characters
MAX_TABLE_CHARS = 256 * 1024 * 1024  # ~10x a 10-minute 500 Hz recording with quaternions


def _bounded_lines(fh: TextIO, name: str, error: Type[Exception]) -> Iterator[str]:
    """The file's lines, refusing an endless line or file (e.g. /dev/zero,
    which csv would otherwise read into memory without end)."""
    total = 0
    while True:
        line = fh.readline(MAX_LINE_CHARS + 1)
        if not line:
            return
        total += len(line)
        if len(line) > MAX_LINE_CHARS:
            raise error("%s: a line is longer than %d KiB: not a CSV table of numbers, check the path"
                        % (name, MAX_LINE_CHARS // 1024))
        if total > MAX_TABLE_CHARS:
            raise error("%s: larger than %d MiB: split the recording" % (name, MAX_TABLE_CHARS >> 20))
        yield line


def read_table(path: str | Path, required: Sequence[str], expected: str, error: Type[Exception],
               what: str) -> Tuple[int, List[str], List[Row]]:
    """Return (header line number, lower-case column names, data rows).

    expected: how the header should look, for messages ("tx,ty,tz,bx,by,bz");
    what: what follows the header, for the empty-file message."""
    name = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # a BOM (Notepad) is not part of the header
    except OSError as e:
        raise error("%s: cannot open (%s)" % (name, e.strerror or e)) from None
    with fh:
        try:
            rows = list(csv.reader(_bounded_lines(fh, name, error)))
        except (csv.Error, UnicodeDecodeError) as e:
            raise error("%s: not a readable CSV file (%s)" % (name, e)) from None
    lines = [(i + 1, r) for i, r in enumerate(rows)
             if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not lines:
        raise error("%s: empty file; expected a header %s and %s" % (name, expected, what))
    hline, header = lines[0]
    cols = [c.strip().lower() for c in header]
    missing = [c for c in required if c not in cols]
    if missing:
        raise error("%s line %d: header lacks column(s) %s; expected %s"
                    % (name, hline, ",".join(missing), expected))
    for lineno, row in lines[1:]:
        if len(row) != len(cols):
            raise error("%s line %d: %d fields, header has %d" % (name, lineno, len(row), len(cols)))
    return hline, cols, lines[1:]


def number(row: List[str], j: int, col: str, name: str, lineno: int, error: Type[Exception]) -> float:
    try:
        return float(row[j])
    except ValueError:
        raise error("%s line %d: column %s is not a number: %r" % (name, lineno, col, row[j].strip())) from None
