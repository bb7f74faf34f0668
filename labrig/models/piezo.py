"""Piezoceramic patch materials and the reduced constants of thin patches in beams and plates.

A thin patch poled through its thickness (direction 3) with electrodes on both faces is described by
its short-circuit compliances ``s11E``, ``s12E``, the strain constant ``d31`` and the free
permittivity ``eps33T``. Under the beam assumption (stress only along the beam) and the plate
assumption (plane stress) the constitutive law reduces to the constants below; see IEEE Std
176-1987, "IEEE Standard on Piezoelectricity", and Preumont (2011), "Vibration Control of Active
Structures", ch. 4.
"""

from __future__ import annotations

from dataclasses import dataclass

EPS0_F_PER_M = 8.8541878128e-12
"""Vacuum permittivity (CODATA 2018)."""


@dataclass(frozen=True)
class PiezoMaterial:
    """A transversely isotropic piezoceramic, in SI units.

    Attributes:
        d31_m_per_v: transverse strain constant d31 (m/V = C/N), negative for PZT.
        s11e_m2_per_n: short-circuit compliance s11^E (m^2/N).
        s12e_m2_per_n: short-circuit compliance s12^E (m^2/N), negative.
        eps33t_rel: free relative permittivity eps33^T / eps0.
        density_kg_m3: mass density (kg/m^3).
        name: a label for reports.

    Example:
        >>> round(PZT5A.youngs_modulus_pa / 1e9, 1)
        61.0
    """

    d31_m_per_v: float
    s11e_m2_per_n: float
    s12e_m2_per_n: float
    eps33t_rel: float
    density_kg_m3: float
    name: str = "custom"

    def __post_init__(self) -> None:
        checks = {
            "s11e_m2_per_n": self.s11e_m2_per_n > 0,
            "eps33t_rel": self.eps33t_rel > 0,
            "density_kg_m3": self.density_kg_m3 > 0,
            "s12e_m2_per_n": -self.s11e_m2_per_n < self.s12e_m2_per_n < self.s11e_m2_per_n,
        }
        for key, ok in checks.items():
            if not ok:
                raise ValueError(f"PiezoMaterial.{key} is out of range: {getattr(self, key)!r}")
        if self.eps33_beam_f_per_m <= 0 or self.eps33_plate_f_per_m <= 0:
            raise ValueError("PiezoMaterial: d31 is too large for the permittivity (eps33* <= 0)")

    @property
    def eps33t_f_per_m(self) -> float:
        """Free permittivity eps33^T (F/m)."""
        return self.eps33t_rel * EPS0_F_PER_M

    @property
    def youngs_modulus_pa(self) -> float:
        """Short-circuit Young's modulus 1 / s11^E (Pa)."""
        return 1.0 / self.s11e_m2_per_n

    @property
    def poisson_ratio(self) -> float:
        """Poisson's ratio -s12^E / s11^E."""
        return -self.s12e_m2_per_n / self.s11e_m2_per_n

    @property
    def e31_beam_c_per_m2(self) -> float:
        """Beam-form piezoelectric constant e31* = d31 / s11^E (C/m^2)."""
        return self.d31_m_per_v / self.s11e_m2_per_n

    @property
    def eps33_beam_f_per_m(self) -> float:
        """Beam-form permittivity eps33* = eps33^T - d31^2 / s11^E (F/m)."""
        return self.eps33t_f_per_m - self.d31_m_per_v**2 / self.s11e_m2_per_n

    @property
    def e31_plate_c_per_m2(self) -> float:
        """Plate-form piezoelectric constant e31p = d31 / (s11^E + s12^E) (C/m^2)."""
        return self.d31_m_per_v / (self.s11e_m2_per_n + self.s12e_m2_per_n)

    @property
    def eps33_plate_f_per_m(self) -> float:
        """Plate-form permittivity eps33p = eps33^T - 2 d31^2 / (s11^E + s12^E) (F/m)."""
        return self.eps33t_f_per_m - 2.0 * self.d31_m_per_v**2 / (
            self.s11e_m2_per_n + self.s12e_m2_per_n
        )


PZT5A = PiezoMaterial(
    d31_m_per_v=-171e-12,
    s11e_m2_per_n=16.4e-12,
    s12e_m2_per_n=-5.74e-12,
    eps33t_rel=1700.0,
    density_kg_m3=7750.0,
    name="PZT-5A",
)
"""PZT-5A (Navy type II): the classic data set, e.g. Morgan Electro Ceramics / APC data sheets."""

PIC255 = PiezoMaterial(
    d31_m_per_v=-180e-12,
    s11e_m2_per_n=16.1e-12,
    s12e_m2_per_n=-5.64e-12,
    eps33t_rel=1750.0,
    density_kg_m3=7800.0,
    name="PIC255",
)
"""PI Ceramic PIC255 data sheet (d31, s11E, eps33T, density); s12E is not on the sheet and is taken
as -0.35 s11E, the Poisson ratio of PZT-5A."""

MATERIALS = {"PZT-5A": PZT5A, "PIC255": PIC255}
"""Named presets accepted by ``[plant.material] preset``."""
