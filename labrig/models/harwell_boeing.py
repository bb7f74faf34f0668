"""Harwell-Boeing sparse matrix files as ANSYS ``HBMAT`` writes them, and ANSYS ``.mapping`` files.

Format: Duff, Grimes and Lewis (1992), "Users' guide for the Harwell-Boeing sparse matrix
collection" (RAL-92-086): a 4- or 5-line header (title and key; card counts; matrix type and sizes;
the four Fortran formats of pointers, indices, values and right-hand sides; the right-hand-side
header), then column pointers, row indices, values and right-hand sides, 1-based, column by column.
Symmetric (``?SA``) files store one triangle. Values are fixed-width Fortran fields, with ``D`` or
``E`` exponents, an optional ``kP`` scale factor and the exponent letter dropped for three-digit
exponents. ``scipy.io.hb_read`` reads unsymmetric files without right-hand side only.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from labrig.errors import ConfigError

_FORMAT = re.compile(
    r"^\(\s*(?:(?P<scale>[+-]?\d+)\s*P\s*,?\s*)?(?P<repeat>\d*)\s*(?P<kind>[IEDFG])\s*"
    r"(?P<width>\d+)(?:\.(?P<digits>\d+))?(?:E(?P<exp>\d+))?\s*\)$",
    re.IGNORECASE,
)
_NO_LETTER = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+))([+-]\d+)$")


@dataclass(frozen=True)
class FortranFormat:
    """A one-item Fortran edit descriptor such as ``(1P,4D20.12)`` or ``(16I5)``.

    Example:
        >>> f = FortranFormat.parse("(1P,4D20.12)")
        >>> (f.repeat, f.kind, f.width, f.digits, f.scale)
        (4, 'D', 20, 12, 1)
    """

    repeat: int
    kind: str
    width: int
    digits: int = 0
    scale: int = 0
    exp_digits: int = 0

    @classmethod
    def parse(cls, text: str) -> FortranFormat:
        """Parse a format string; raises ``ValueError`` naming it when it is not understood."""
        m = _FORMAT.match(text.strip().replace(" ", ""))
        if not m:
            raise ValueError(f"unsupported Fortran format {text.strip()!r}")
        return cls(
            repeat=int(m["repeat"] or 1), kind=m["kind"].upper(), width=int(m["width"]),
            digits=int(m["digits"] or 0), scale=int(m["scale"] or 0),
            exp_digits=int(m["exp"] or 0),
        )

    def __str__(self) -> str:
        scale = f"{self.scale}P," if self.scale else ""
        if self.kind == "I":
            return f"({self.repeat}I{self.width})"
        exp = f"E{self.exp_digits}" if self.exp_digits else ""
        return f"({scale}{self.repeat}{self.kind}{self.width}.{self.digits}{exp})"

    def format_value(self, x: float) -> str:
        """One field, right-justified to ``width``."""
        if self.kind == "I":
            text = str(int(x))
        else:
            text = self._real(float(x))
        if len(text) > self.width:
            raise ValueError(f"{x!r} does not fit the format {self}")
        return text.rjust(self.width)

    def _real(self, x: float) -> str:
        letter = "E" if self.kind in "EG" else self.kind
        if self.kind == "F":
            return f"{x * 10.0**self.scale:.{self.digits}f}"
        if x == 0.0 or not math.isfinite(x):
            mant, exp = (f"{0.0:.{self.digits}f}", 0) if x == 0.0 else (str(x), 0)
            if not math.isfinite(x):
                raise ValueError(f"cannot write a non-finite value {x!r}")
        else:
            sig = self.digits if self.scale <= 0 else self.digits + 1
            m_text, e_text = f"{abs(x):.{sig - 1}e}".split("e")
            digits, exp = m_text.replace(".", ""), int(e_text) + 1
            if self.scale > 0:
                mant = digits[: self.scale] + "." + digits[self.scale:]
                exp -= self.scale
            else:
                mant = "0." + digits
            mant = ("-" if x < 0 else "") + mant
        ndig = self.exp_digits or 2
        if abs(exp) >= 10**ndig:
            if self.exp_digits or abs(exp) >= 1000:
                raise ValueError(f"{x!r} has an exponent too large for the format {self}")
            return f"{mant}{'+' if exp >= 0 else '-'}{abs(exp):03d}"
        return f"{mant}{letter}{'+' if exp >= 0 else '-'}{abs(exp):0{ndig}d}"


def _fortran_float(field: str) -> float:
    s = field.strip().upper().replace("D", "E")
    if not s:
        return 0.0
    m = _NO_LETTER.match(s)
    if m:
        s = f"{m[1]}E{m[2]}"
    return float(s)


def _read_fields(lines: list[str], fmt: FortranFormat, count: int, what: str, path: Path) -> list:
    out: list = []
    for line in lines:
        for k in range(fmt.repeat):
            if len(out) == count:
                break
            field = line[k * fmt.width:(k + 1) * fmt.width]
            if not field.strip():
                continue
            try:
                out.append(int(field) if fmt.kind == "I" else _fortran_float(field))
            except ValueError as exc:
                raise ConfigError(path, what, f"numbers in the format {fmt}", field) from exc
    if len(out) != count:
        raise ConfigError(path, what, f"{count} entries", len(out))
    return out


@dataclass
class HBMatrix:
    """A matrix read from a Harwell-Boeing file.

    Attributes:
        matrix: the full matrix (nrow, ncol), csc; a symmetric file is expanded to both triangles.
        title, key: header text; mxtype: e.g. "RSA".
        rhs: right-hand sides (nrow, nrhs) or None; guess, exact: starting guesses and exact
            solutions when the file has them, else None.
    """

    matrix: sp.csc_matrix
    title: str
    key: str
    mxtype: str
    rhs: np.ndarray | None = None
    guess: np.ndarray | None = None
    exact: np.ndarray | None = None


def read_hb(path: str | Path) -> HBMatrix:
    """Read an assembled Harwell-Boeing file (RSA/RUA/RZA/RRA/PSA/PUA, with or without RHS).

    Example:
        >>> import scipy.sparse as sp, tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "k.matrix")
        >>> write_hb(p, sp.csc_matrix([[2.0, -1.0], [-1.0, 2.0]]))
        >>> read_hb(p).matrix.toarray().tolist()
        [[2.0, -1.0], [-1.0, 2.0]]
    """
    path = Path(path)
    lines = path.read_text().splitlines()
    if len(lines) < 4:
        raise ConfigError(path, "header", "at least four header lines", len(lines))
    title, key = lines[0][:72].rstrip(), lines[0][72:80].strip()
    try:
        cards = [int(lines[1][14 * k:14 * (k + 1)] or 0) for k in range(5)]
    except ValueError as exc:
        raise ConfigError(path, "header.line2", "five I14 card counts", lines[1]) from exc
    _total, ptrcrd, indcrd, valcrd, rhscrd = cards
    mxtype = lines[2][:3].upper()
    try:
        nrow, ncol, nnz, neltvl = (int(lines[2][14 + 14 * k:28 + 14 * k] or 0) for k in range(4))
    except ValueError as exc:
        raise ConfigError(path, "header.line3", "the type and four I14 sizes", lines[2]) from exc
    if len(mxtype) != 3 or mxtype[0] not in "RP" or mxtype[1] not in "SURZ" or mxtype[2] != "A":
        raise ConfigError(path, "header.mxtype", "an assembled real or pattern type such as RSA",
                          mxtype)
    fmt_line = lines[3].ljust(72)
    try:
        ptrfmt = FortranFormat.parse(fmt_line[0:16])
        indfmt = FortranFormat.parse(fmt_line[16:32])
        valfmt = FortranFormat.parse(fmt_line[32:52]) if mxtype[0] == "R" else None
    except ValueError as exc:
        raise ConfigError(path, "header.formats", "Fortran formats such as (10I8), (4D20.12)",
                          fmt_line.strip()) from exc
    start = 4
    rhstyp, nrhs = "", 0
    if rhscrd > 0:
        if len(lines) < 5:
            raise ConfigError(path, "header.line5", "a right-hand-side header", None)
        rhstyp = lines[4][:3].upper().ljust(3)
        nrhs = int(lines[4][14:28] or 0)
        start = 5
    ptr_lines = lines[start:start + ptrcrd]
    ind_lines = lines[start + ptrcrd:start + ptrcrd + indcrd]
    val_lines = lines[start + ptrcrd + indcrd:start + ptrcrd + indcrd + valcrd]
    rhs_lines = lines[start + ptrcrd + indcrd + valcrd:start + ptrcrd + indcrd + valcrd + rhscrd]
    ptr = np.array(_read_fields(ptr_lines, ptrfmt, ncol + 1, "pointers", path)) - 1
    ind = np.array(_read_fields(ind_lines, indfmt, nnz, "row_indices", path)) - 1
    if valfmt is None:
        val = np.ones(nnz)
    else:
        val = np.array(_read_fields(val_lines, valfmt, nnz, "values", path), dtype=float)
    if ptr[0] != 0 or ptr[-1] != nnz or np.any(np.diff(ptr) < 0):
        raise ConfigError(path, "pointers", f"ascending from 1 to {nnz + 1}", None)
    if nnz and (ind.min() < 0 or ind.max() >= nrow):
        raise ConfigError(path, "row_indices", f"between 1 and {nrow}", None)
    A = sp.csc_matrix((val, ind, ptr), shape=(nrow, ncol))
    if mxtype[1] in "SZ":
        sign = 1.0 if mxtype[1] == "S" else -1.0
        off = A - sp.diags(A.diagonal())
        A = (A + sign * off.T).tocsc()
    out = HBMatrix(matrix=A.tocsc(), title=title, key=key, mxtype=mxtype)
    if rhscrd > 0:
        if rhstyp[0] != "F":
            raise ConfigError(path, "header.rhstyp", "'F' (full right-hand sides)", rhstyp)
        rhsfmt = FortranFormat.parse(fmt_line[52:72])
        parts = 1 + (rhstyp[1] == "G") + (rhstyp[2] == "X")
        vals = np.array(_read_fields(rhs_lines, rhsfmt, nrow * nrhs * parts, "rhs", path))
        blocks = vals.reshape(parts, nrhs, nrow).transpose(0, 2, 1)
        out.rhs = blocks[0]
        k = 1
        if rhstyp[1] == "G":
            out.guess, k = blocks[k], k + 1
        if rhstyp[2] == "X":
            out.exact = blocks[k]
    return out


def _int_format(largest: int, per_line: int | None = None) -> FortranFormat:
    width = len(str(max(largest, 1))) + 1
    return FortranFormat(repeat=per_line or max(1, 80 // width), kind="I", width=width)


def _card_lines(values: np.ndarray, fmt: FortranFormat) -> list[str]:
    items = [fmt.format_value(v) for v in values]
    return ["".join(items[k:k + fmt.repeat]) for k in range(0, len(items), fmt.repeat)]


def write_hb(
    path: str | Path,
    matrix: sp.spmatrix | np.ndarray,
    *,
    symmetric: bool | None = None,
    rhs: np.ndarray | None = None,
    title: str = "labrig matrix",
    key: str = "LABRIG",
    value_format: str = "(1P,3D25.16)",
    four_formats: bool | None = None,
) -> None:
    """Write an assembled real matrix in Harwell-Boeing format, as ANSYS ``HBMAT`` does.

    Args:
        matrix: (nrow, ncol) matrix.
        symmetric: write ``RSA`` (lower triangle only) when True, ``RUA`` when False; by default
            ``RSA`` for a symmetric square matrix.
        rhs: optional right-hand sides (nrow,) or (nrow, nrhs), written full (``F``).
        value_format: Fortran format of values and right-hand sides; the default with 17
            significant digits and ``D`` exponents round-trips doubles exactly.
        four_formats: write the right-hand-side format string even without right-hand sides, as
            ANSYS does; by default for symmetric files and files with right-hand sides
            (``scipy.io.hb_read`` refuses four format strings, and symmetric files anyway).

    Example:
        >>> import scipy.sparse as sp, tempfile, os
        >>> write_hb(os.path.join(tempfile.mkdtemp(), "m.matrix"), sp.eye(3), rhs=[1.0, 2.0, 3.0])
    """
    A = sp.csc_matrix(matrix, dtype=float)
    A.sum_duplicates()
    A.sort_indices()
    nrow, ncol = A.shape
    if symmetric is None:
        symmetric = nrow == ncol and abs(A - A.T).max() <= 1e-14 * max(abs(A).max(), 1e-300)
    if symmetric:
        if nrow != ncol:
            raise ValueError("write_hb: a symmetric matrix must be square")
        A = sp.tril(A, format="csc")
        A.sort_indices()
    four = bool(symmetric) if four_formats is None else four_formats
    valfmt = FortranFormat.parse(value_format)
    if valfmt.kind == "I":
        raise ValueError(f"write_hb: value_format must be a real format, got {value_format!r}")
    ptrfmt = _int_format(A.nnz + 1)
    indfmt = _int_format(nrow)
    ptr_lines = _card_lines(A.indptr + 1, ptrfmt)
    ind_lines = _card_lines(A.indices + 1, indfmt)
    val_lines = _card_lines(A.data, valfmt)
    rhs_lines: list[str] = []
    nrhs = 0
    if rhs is not None:
        R = np.asarray(rhs, dtype=float).reshape(nrow, -1)
        nrhs = R.shape[1]
        rhs_lines = _card_lines(R.T.ravel(), valfmt)
    total = len(ptr_lines) + len(ind_lines) + len(val_lines) + len(rhs_lines)
    mxtype = "RSA" if symmetric else "RUA"
    head = [
        f"{title[:72]:<72}{key[:8]:<8}",
        "".join(f"{n:14d}" for n in (total, len(ptr_lines), len(ind_lines), len(val_lines),
                                    len(rhs_lines))),
        f"{mxtype:<3}{'':11}" + "".join(f"{n:14d}" for n in (nrow, ncol, A.nnz, 0)),
        f"{str(ptrfmt):<16}{str(indfmt):<16}{str(valfmt):<20}"
        + (f"{str(valfmt):<20}" if nrhs or four else ""),
    ]
    if nrhs:
        head.append(f"{'F':<3}{'':11}{nrhs:14d}{0:14d}")
    text = "\n".join(line.rstrip() for line in head + ptr_lines + ind_lines + val_lines
                     + rhs_lines)
    Path(path).write_text(text + "\n")


def read_mapping(path: str | Path) -> list[tuple[int, int, str]]:
    """Read an ANSYS ``.mapping`` file: one ``equation node label`` row per matrix equation.

    Header lines (such as ``Matrix Eqn  Node  DOF``) are skipped.

    Returns:
        ``[(equation (1-based), node, label), ...]`` ordered by equation.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "k.mapping")
        >>> write_mapping(p, [(1, "UZ"), (1, "ROTY")])
        >>> read_mapping(p)
        [(1, 1, 'UZ'), (2, 1, 'ROTY')]
    """
    path = Path(path)
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or not parts[0].lstrip("-").isdigit():
            continue
        if len(parts) < 3 or not parts[1].lstrip("-").isdigit():
            raise ConfigError(path, f"line{number}", "'equation node label'", line.strip())
        rows.append((int(parts[0]), int(parts[1]), parts[2].upper()))
    rows.sort()
    eqs = [r[0] for r in rows]
    if eqs != list(range(1, len(rows) + 1)):
        raise ConfigError(path, "equations", "the numbers 1..N, each once", eqs[:10])
    return rows


def write_mapping(path: str | Path, dofs: list[tuple[int, str]]) -> None:
    """Write an ANSYS-style ``.mapping`` file for the (node, label) of each equation, in order."""
    lines = [" Matrix Eqn      Node       DOF"]
    lines += [f"{k:11d}{node:10d}{label:>10}" for k, (node, label) in enumerate(dofs, 1)]
    Path(path).write_text("\n".join(lines) + "\n")
