"""Experimental modal analysis: FRFs from test records, poly-reference LSCF poles, LSFD mode
shapes, stabilisation diagrams, MAC.

Typical use (what ``labrig run plate-modal`` does)::

    from labrig import modal
    design = modal.orthogonal_multisine(rig.actuators, 5000, 500.0, (2.0, 130.0),
                                        amplitude_v=20.0, n_periods=3, seed=1)
    acq = rig.acquire(n_samples=design.n_samples, excitation=design.values(),
                      sample_rate_hz=500.0)
    frf = modal.frf_periodic(acq.actuators, acq.sensors, design,
                             output_names=acq.sensor_names)
    modes = modal.read_modal_result("run.h5")       # a stored modal.ModalResult

The result type :class:`ModalResult` (frequencies in Hz, damping ratios, complex mode shapes over
the named sensors, participation over the named actuators) is what FEM updating reads.
"""

from labrig.modal.frf import (
    FRF_KIND,
    FrequencyResponse,
    OrthogonalMultisine,
    frf_periodic,
    frf_random,
    orthogonal_multisine,
    read_frf,
)
from labrig.modal.result import (
    KIND,
    ModalResult,
    modal_from_poles,
    modal_from_statespace,
    read_modal_result,
)

__all__ = [
    "FRF_KIND",
    "KIND",
    "FrequencyResponse",
    "ModalResult",
    "OrthogonalMultisine",
    "frf_periodic",
    "frf_random",
    "modal_from_poles",
    "modal_from_statespace",
    "orthogonal_multisine",
    "read_frf",
    "read_modal_result",
]
