"""System identification: excitation signals, data records, subspace and PEM estimators, validation.

Typical use (MATLAB's ``n4sid`` / ``ssest`` / ``compare`` / ``resid``)::

    import labrig
    from labrig import ident
    data = ident.IdData.from_run(labrig.open_run("run.h5")).detrend()
    est, val = data.split(0.5)
    model = ident.pem(est, 14)                  # innovations form, prediction focus
    ident.compare(model, val).fit_percent       # x0 estimated on val
    ident.residual_test(model, val).passed      # 99 % whiteness / independence tests
    model.modal_table()                         # frequency (Hz), damping ratio per mode
    banded = ident.pem(est, 14, band_hz=(3, 600))  # modes in the excited band + residual modes
    banded.modal_table(), banded.residual_modes()  # the two apart

Modules: ``data`` (records), ``signals`` (excitations), ``subspace`` (N4SID/MOESP),
``prediction_error`` (PEM), ``validation``, ``modal`` (modal views); the estimators are
functions of the same short names (``n4sid``, ``pem``) at the package level.
"""

from labrig.ident.data import IdData
from labrig.ident.modal import Mode, d2c, modal_statespace, modal_table
from labrig.ident.prediction_error import MIN_DAMPING, PemResult, initial_estimate, pem
from labrig.ident.signals import (
    Excitation,
    check_limits,
    chirp,
    crest_factor,
    multisine,
    prbs,
    schroeder_phases,
)
from labrig.ident.subspace import SubspaceResult, add_innovations_gain, choose_order, n4sid
from labrig.ident.validation import (
    CompareResult,
    FrequencyCheck,
    ResidualTest,
    compare,
    fit_percent,
    frequency_check,
    frequency_response,
    predict,
    residual_test,
)

__all__ = [
    "CompareResult",
    "Excitation",
    "FrequencyCheck",
    "IdData",
    "MIN_DAMPING",
    "Mode",
    "PemResult",
    "ResidualTest",
    "SubspaceResult",
    "add_innovations_gain",
    "check_limits",
    "chirp",
    "choose_order",
    "compare",
    "crest_factor",
    "d2c",
    "fit_percent",
    "frequency_check",
    "frequency_response",
    "initial_estimate",
    "modal_statespace",
    "modal_table",
    "multisine",
    "n4sid",
    "pem",
    "prbs",
    "predict",
    "residual_test",
    "schroeder_phases",
]
