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

from labrig.modal.extract import ModalAnalysis, identify_modes, mode_indicator_db
from labrig.modal.frf import (
    FRF_KIND,
    FrequencyResponse,
    OrthogonalMultisine,
    frf_periodic,
    frf_random,
    orthogonal_multisine,
    read_frf,
)
from labrig.modal.lscf import LscfPoles, plscf
from labrig.modal.lsfd import LsfdFit, lsfd
from labrig.modal.mac import ModeComparison, compare_modes, mac, mac_figure
from labrig.modal.reference import nominal_fem_modes
from labrig.modal.result import (
    KIND,
    ModalResult,
    modal_from_poles,
    modal_from_statespace,
    read_modal_result,
)
from labrig.modal.stabilisation import (
    STATUS_LABELS,
    SelectedPoles,
    StabilisationDiagram,
    select_poles,
    stabilisation,
)

__all__ = [
    "FRF_KIND", "KIND", "STATUS_LABELS", "FrequencyResponse", "LscfPoles", "LsfdFit",
    "ModalAnalysis", "ModalResult", "ModeComparison", "OrthogonalMultisine", "SelectedPoles",
    "StabilisationDiagram", "compare_modes", "frf_periodic", "frf_random", "identify_modes",
    "lsfd", "mac", "mac_figure", "modal_from_poles", "modal_from_statespace", "mode_indicator_db",
    "nominal_fem_modes", "orthogonal_multisine", "plscf", "read_frf", "read_modal_result",
    "select_poles", "stabilisation",
]
