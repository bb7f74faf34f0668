"""Structured H-infinity synthesis: norm, LFT and weights, tunable blocks, structured optimizer.

The public API (everything importable from ``labrig.synthesis``)::

    hinfnorm, peak_singular_vectors, freqresp, FrequencyResponse
                                                      H-infinity norm, peak vectors, responses
    StaticGain, LocalBlock, StateSpaceBlock, Tunable   tunable blocks
    Decentralized, Distributed, grid_graph            decentralized / distributed compositions
    weight, performance_weight, select_outputs, augmented_plant, AugmentedPlant
    lft, split_plant, closed_loop_matrices, closed_loop_derivatives
    hinfstruct, HinfstructResult, StartInfo, Options, NoStabilizingControllerError
    hinfsyn_reference, ReferenceResult                verified full-order optimal level

Example (a static output feedback on a first-order plant)::

    >>> import control
    >>> from labrig.synthesis import StaticGain, hinfstruct
    >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])
    >>> res = hinfstruct(P, StaticGain(1, 1), nmeas=1, ncon=1, starts=2, workers=1)
    >>> round(res.gamma, 4)
    0.7071
"""

from labrig.synthesis.blocks import LocalBlock, StateSpaceBlock, StaticGain, Tunable
from labrig.synthesis.hinfnorm import FrequencyResponse, freqresp, hinfnorm, peak_singular_vectors
from labrig.synthesis.lft import (
    closed_loop_derivatives,
    closed_loop_matrices,
    lft,
    split_plant,
)
from labrig.synthesis.optimizer import (
    HinfstructResult,
    NoStabilizingControllerError,
    Options,
    StartInfo,
    hinfstruct,
)
from labrig.synthesis.reference import ReferenceResult, hinfsyn_reference
from labrig.synthesis.structures import Decentralized, Distributed, grid_graph
from labrig.synthesis.weights import (
    AugmentedPlant,
    augmented_plant,
    performance_weight,
    select_outputs,
    weight,
)

__all__ = [
    "AugmentedPlant",
    "Decentralized",
    "Distributed",
    "FrequencyResponse",
    "HinfstructResult",
    "LocalBlock",
    "NoStabilizingControllerError",
    "Options",
    "ReferenceResult",
    "StartInfo",
    "StateSpaceBlock",
    "StaticGain",
    "Tunable",
    "augmented_plant",
    "closed_loop_derivatives",
    "closed_loop_matrices",
    "freqresp",
    "grid_graph",
    "hinfnorm",
    "hinfstruct",
    "hinfsyn_reference",
    "lft",
    "peak_singular_vectors",
    "performance_weight",
    "select_outputs",
    "split_plant",
    "weight",
]
