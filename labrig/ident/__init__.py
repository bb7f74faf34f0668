"""System identification: excitation signals, data records, subspace and PEM estimators, validation.

Typical use (MATLAB's ``n4sid`` / ``ssest`` / ``compare`` / ``resid``)::

    from labrig import ident
    data = ident.IdData.from_run(labrig.open_run("run.h5")).detrend()
    est, val = data.split(0.5)
    model = ident.pem(est, 14, focus="simulation")
    ident.compare(model, val).fit_percent
    ident.residual_test(model, val).passed
"""

from labrig.ident.data import IdData
from labrig.ident.modal import Mode, d2c, modal_statespace, modal_table
from labrig.ident.pem import PemResult, initial_estimate, pem
from labrig.ident.signals import (
    Excitation,
    check_limits,
    chirp,
    crest_factor,
    multisine,
    prbs,
    schroeder_phases,
)
from labrig.ident.subspace import SubspaceResult, choose_order, n4sid

__all__ = [
    "Excitation",
    "IdData",
    "Mode",
    "PemResult",
    "SubspaceResult",
    "check_limits",
    "chirp",
    "choose_order",
    "crest_factor",
    "d2c",
    "initial_estimate",
    "modal_statespace",
    "modal_table",
    "multisine",
    "n4sid",
    "pem",
    "prbs",
    "schroeder_phases",
]
