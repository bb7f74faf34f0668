"""Harwell-Boeing files as ANSYS HBMAT writes them: our reader and writer, against scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig.errors import ConfigError
from labrig.models import (
    FortranFormat,
    beam,
    plate,
    read_hb,
    read_mapping,
    write_hb,
    write_mapping,
)


def test_round_trip_of_our_fem_matrices_is_exact(tmp_path):
    m = plate(n_x=4, n_y=4)
    K, M, _ = m.structure.full_matrices()
    for A, name in ((K, "K"), (M, "M")):
        path = tmp_path / f"{name}.matrix"
        write_hb(path, A)
        text = path.read_text().splitlines()
        assert text[2].startswith("RSA")
        assert "D" in text[5] or "D" in text[-1]
        back = read_hb(path)
        assert back.mxtype == "RSA" and back.rhs is None
        assert (back.matrix != A).nnz == 0  # 17 significant digits: bit-exact


def test_symmetric_file_stores_the_lower_triangle_only(tmp_path):
    A = sp.csc_matrix(np.array([[4.0, 1.0, 0.0], [1.0, 5.0, 2.0], [0.0, 2.0, 6.0]]))
    write_hb(tmp_path / "a.matrix", A)
    lines = (tmp_path / "a.matrix").read_text().splitlines()
    nnz = int(lines[2][42:56])
    assert nnz == 5  # 3 diagonal + 2 below


def test_right_hand_side_round_trip(tmp_path):
    A = beam(n_elements=5).K
    rhs = np.arange(A.shape[0] * 2, dtype=float).reshape(-1, 2) - 3.5
    write_hb(tmp_path / "k.matrix", A, rhs=rhs)
    header = (tmp_path / "k.matrix").read_text().splitlines()
    assert header[4].startswith("F") and int(header[1][56:70]) > 0
    back = read_hb(tmp_path / "k.matrix")
    np.testing.assert_array_equal(back.rhs, rhs)
    assert (back.matrix != A).nnz == 0


def test_scipy_reads_our_unsymmetric_files(tmp_path):
    A = sp.random(40, 25, density=0.15, random_state=3, format="csc")
    A.data = A.data * 1e5 - 3e4
    path = tmp_path / "a.rua"
    write_hb(path, A, symmetric=False, value_format="(3E25.16)")
    ours = read_hb(path).matrix
    theirs = scipy.io.hb_read(str(path)).tocsc()
    assert abs(ours - theirs).max() <= 1e-15 * abs(A).max()
    assert abs(ours - A).max() <= 1e-15 * abs(A).max()


def test_four_format_strings_without_rhs_as_ansys_writes_them(tmp_path):
    A = sp.random(20, 20, density=0.2, random_state=5, format="csc")
    write_hb(tmp_path / "four.rua", A, symmetric=False, four_formats=True)
    formats = (tmp_path / "four.rua").read_text().splitlines()[3]
    assert formats.count("(") == 4
    assert (read_hb(tmp_path / "four.rua").matrix != A).nnz == 0
    with pytest.raises(ValueError, match="Expected 3 formats"):
        scipy.io.hb_read(str(tmp_path / "four.rua"))  # why the ANSYS route needs its own reader
    K = beam(n_elements=4).K
    write_hb(tmp_path / "k.matrix", K)
    assert (tmp_path / "k.matrix").read_text().splitlines()[3].count("(") == 4
    assert (read_hb(tmp_path / "k.matrix").matrix != K).nnz == 0


def test_we_read_what_scipy_writes(tmp_path):
    A = sp.random(30, 30, density=0.2, random_state=4, format="csc")
    scipy.io.hb_write(str(tmp_path / "s.rua"), A)
    back = read_hb(tmp_path / "s.rua")
    assert back.mxtype == "RUA"
    np.testing.assert_allclose(back.matrix.toarray(), A.toarray(), rtol=1e-15)


ANSYS_LIKE = """\
Stiffness matrix from ANSYS                                             KEY
             5             1             1             2             1
RSA                        3             3             5             0
(4I5)           (5I5)           (1P,4D20.12)        (1P,4D20.12)
F                          1             0
    1    3    5    6
    1    2    2    3    3
  2.000000000000D+00 -1.000000000000D+00  2.000000000000D+00 -1.000000000000D+00
  1.000000000000-100
  1.000000000000D+00  0.000000000000D+00  1.000000000000D+00
"""


def test_reads_a_hand_written_ansys_style_file(tmp_path):
    path = tmp_path / "ansys.matrix"
    path.write_text(ANSYS_LIKE)
    hb = read_hb(path)
    expected = np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1e-100]])
    np.testing.assert_array_equal(hb.matrix.toarray(), expected)
    np.testing.assert_array_equal(hb.rhs[:, 0], [1.0, 0.0, 1.0])
    assert hb.title == "Stiffness matrix from ANSYS" and hb.key == "KEY"


@settings(max_examples=60, deadline=None, database=None)
@given(x=st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300),
       scale=st.sampled_from([0, 1]), letter=st.sampled_from("DE"))
def test_fortran_real_fields_round_trip(x, scale, letter):
    fmt = FortranFormat(repeat=3, kind=letter, width=25, digits=16 if scale else 17, scale=scale)
    field = fmt.format_value(x)
    assert len(field) == 25
    from labrig.models.harwell_boeing import _fortran_float

    assert _fortran_float(field) == pytest.approx(x, rel=1e-16, abs=1e-300)


def test_format_strings_parse_and_print():
    for text in ("(16I5)", "(1P,4D20.12)", "(3E25.16)", "(1P4E20.12)", "(5E16.8E3)"):
        f = FortranFormat.parse(text)
        assert FortranFormat.parse(str(f)) == f
    with pytest.raises(ValueError, match="unsupported Fortran format"):
        FortranFormat.parse("(A8)")


def test_mapping_round_trip_and_header(tmp_path):
    dofs = [(1, "UZ"), (1, "ROTY"), (7, "VOLT")]
    write_mapping(tmp_path / "m.mapping", dofs)
    assert read_mapping(tmp_path / "m.mapping") == [(1, 1, "UZ"), (2, 1, "ROTY"), (3, 7, "VOLT")]
    (tmp_path / "bad.mapping").write_text(" Matrix Eqn Node DOF\n 1 1 UX\n 3 1 UY\n")
    with pytest.raises(ConfigError, match="equations"):
        read_mapping(tmp_path / "bad.mapping")


def test_truncated_file_is_reported_with_its_path(tmp_path):
    path = tmp_path / "short.matrix"
    path.write_text("\n".join(ANSYS_LIKE.splitlines()[:7]) + "\n")
    with pytest.raises(ConfigError, match=r"short\.matrix.*values"):
        read_hb(path)
    (tmp_path / "elem.matrix").write_text(ANSYS_LIKE.replace("RSA", "RSE"))
    with pytest.raises(ConfigError, match="mxtype"):
        read_hb(tmp_path / "elem.matrix")
