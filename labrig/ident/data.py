"""Input/output records for identification: :class:`IdData`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal

__all__ = ["IdData"]


def _as_2d(a: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be an (n_samples,) or (n_samples, n_channels) array, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def channel_names(names: Sequence[str] | str | None, n: int, prefix: str,
                  argument: str) -> tuple[str, ...]:
    """``n`` unique channel names: ``names`` checked, or ``prefix1 .. prefixn`` when it is None.

    Examples
    --------
    >>> channel_names(None, 2, "u", "input_names")
    ('u1', 'u2')
    >>> channel_names("y", 1, "y", "output_names")
    ('y',)
    """
    if names is None:
        return tuple(f"{prefix}{i + 1}" for i in range(n))
    if isinstance(names, str):
        names = [names]
    out = tuple(str(s) for s in names)
    if len(out) != n:
        raise ValueError(f"{argument} must name {n} channels, got {len(out)}: {list(out)}")
    if len(set(out)) != n:
        raise ValueError(f"{argument} must be unique, got {list(out)}")
    return out


@dataclass(frozen=True)
class IdData:
    """Sampled input/output record of a system, one row per sample.

    Parameters
    ----------
    u
        (n_samples, n_inputs) inputs, e.g. volts at the actuator patches.
    y
        (n_samples, n_outputs) outputs, e.g. volts at the sensor patches.
    dt
        sample time in seconds.
    input_names, output_names
        channel names (default ``u1..``, ``y1..``).
    units
        mapping channel name -> unit (default ``"V"`` for every channel).

    Examples
    --------
    >>> d = IdData(np.zeros((100, 2)), np.zeros(100), 1e-3, ["act1", "act2"], ["sensor"])
    >>> d.n_samples, d.n_inputs, d.n_outputs, d.sample_rate_hz
    (100, 2, 1, 1000.0)
    """

    u: np.ndarray
    y: np.ndarray
    dt: float
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    units: Mapping[str, str] = field(default_factory=dict)

    def __init__(
        self,
        u: ArrayLike,
        y: ArrayLike,
        dt: float,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
    ):
        uu = _as_2d(u, "u")
        yy = _as_2d(y, "y")
        if uu.shape[0] != yy.shape[0]:
            raise ValueError(f"u and y must have the same number of samples, got {uu.shape[0]} "
                             f"and {yy.shape[0]}")
        try:
            dtf = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt must be a positive sample time in seconds, got {dt!r}") from None
        if not np.isfinite(dtf) or dtf <= 0:
            raise ValueError(f"dt must be a positive sample time in seconds, got {dt!r}")
        inames = channel_names(input_names, uu.shape[1], "u", "input_names")
        onames = channel_names(output_names, yy.shape[1], "y", "output_names")
        if set(inames) & set(onames):
            both = sorted(set(inames) & set(onames))
            raise ValueError(f"input_names and output_names overlap: {both}")
        unit_map = {name: "V" for name in inames + onames}
        for key, value in dict(units or {}).items():
            if key not in unit_map:
                raise ValueError(f"units names an unknown channel {key!r}; channels are "
                                 f"{list(inames + onames)}")
            unit_map[key] = str(value)
        uu.setflags(write=False)
        yy.setflags(write=False)
        object.__setattr__(self, "u", uu)
        object.__setattr__(self, "y", yy)
        object.__setattr__(self, "dt", dtf)
        object.__setattr__(self, "input_names", inames)
        object.__setattr__(self, "output_names", onames)
        object.__setattr__(self, "units", unit_map)

    @property
    def n_samples(self) -> int:
        return int(self.u.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.u.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.y.shape[1])

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / self.dt

    @property
    def time_s(self) -> np.ndarray:
        """(n_samples,) sample times in seconds from 0."""
        return np.arange(self.n_samples) * self.dt

    def _replace(self, u: np.ndarray, y: np.ndarray, dt: float | None = None) -> IdData:
        return IdData(u, y, self.dt if dt is None else dt, self.input_names, self.output_names,
                      self.units)

    def __len__(self) -> int:
        return self.n_samples

    def __getitem__(self, index: slice) -> IdData:
        """Samples ``index`` (a slice) as a new record, e.g. ``data[1000:]``."""
        if not isinstance(index, slice):
            raise TypeError(f"IdData is indexed by a slice of samples, got {type(index).__name__}")
        return self._replace(self.u[index], self.y[index])

    def segment(self, start_s: float, stop_s: float | None = None) -> IdData:
        """Samples with ``start_s <= t < stop_s`` (seconds from the first sample).

        Examples
        --------
        >>> d = IdData(np.arange(10.0), np.arange(10.0), 0.1)
        >>> d.segment(0.5).n_samples
        5
        """
        i0 = int(np.ceil(start_s / self.dt - 1e-9))
        i1 = self.n_samples if stop_s is None else int(np.ceil(stop_s / self.dt - 1e-9))
        if not 0 <= i0 < i1 <= self.n_samples:
            raise ValueError(f"segment [{start_s}, {stop_s}) s is outside the record of "
                             f"{self.n_samples * self.dt:g} s")
        return self._replace(self.u[i0:i1], self.y[i0:i1])

    def detrend(self, kind: str = "constant") -> IdData:
        """Remove the mean (``"constant"``) or a least-squares line (``"linear"``) of every channel.

        Examples
        --------
        >>> d = IdData(np.ones(4) * 2.0, np.arange(4.0), 1.0).detrend("linear")
        >>> bool(np.allclose(d.u, 0) and np.allclose(d.y, 0))
        True
        """
        if kind not in ("constant", "linear"):
            raise ValueError(f"kind must be 'constant' or 'linear', got {kind!r}")
        return self._replace(signal.detrend(self.u, axis=0, type=kind),
                             signal.detrend(self.y, axis=0, type=kind))

    def decimate(self, factor: int, *, ftype: str = "fir") -> IdData:
        """Low-pass filter (zero phase) then keep every ``factor``-th sample.

        The anti-aliasing filter is scipy's: an order-30 Hamming FIR (``ftype="fir"``, cut off
        at the new Nyquist frequency, -6 dB there) or an order-8 Chebyshev I (``"iir"``, cut off
        at 0.8 of it), applied forwards and backwards to inputs and outputs alike, so the
        input-output relation in the retained band is unchanged.

        Examples
        --------
        >>> d = IdData(np.random.default_rng(0).normal(size=(1000, 1)), np.zeros(1000), 1e-3)
        >>> d.decimate(4).dt
        0.004
        """
        if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
            raise ValueError(f"factor must be an integer >= 1, got {factor!r}")
        if ftype not in ("fir", "iir"):
            raise ValueError(f"ftype must be 'fir' or 'iir', got {ftype!r}")
        if factor == 1:
            return self
        if self.n_samples < 27 * factor:
            raise ValueError(f"decimate needs at least {27 * factor} samples for factor {factor}, "
                             f"got {self.n_samples}")
        u = signal.decimate(self.u, factor, ftype=ftype, axis=0, zero_phase=True)
        y = signal.decimate(self.y, factor, ftype=ftype, axis=0, zero_phase=True)
        return self._replace(u, y, self.dt * factor)

    def prefilter(self, numerator: ArrayLike, denominator: ArrayLike, *,
                  inputs: bool = True, outputs: bool = True) -> IdData:
        """Channels filtered by the discrete transfer function ``numerator / denominator``
        (coefficients of ``z^-1``, as ``scipy.signal.lfilter``), from rest at the first sample.

        Filtering inputs and outputs with the same filter leaves the input-output relation
        unchanged (a prefilter that shapes the criterion). Filtering only the inputs with a known
        dynamic ``F`` in series with the outputs (a sensor front end) turns ``y = G F u`` into
        ``y = G (F u)``: the record then relates ``F u`` to ``y``, and ``G`` is identified without
        ``F``. Start from the beginning of the record (before dropping transients), so that the
        filter's own transient matches the one the physical filter had.

        Examples
        --------
        >>> d = IdData(np.ones(3), np.ones(3), 1.0).prefilter([1.0, -1.0], [1.0], outputs=False)
        >>> d.u[:, 0].tolist(), d.y[:, 0].tolist()
        ([1.0, 0.0, 0.0], [1.0, 1.0, 1.0])
        """
        b = np.atleast_1d(np.asarray(numerator, dtype=float))
        a = np.atleast_1d(np.asarray(denominator, dtype=float))
        if b.ndim != 1 or a.ndim != 1 or a.size == 0 or a[0] == 0:
            raise ValueError(f"numerator and denominator must be 1-D coefficient arrays with "
                             f"denominator[0] != 0, got {b.tolist()} and {a.tolist()}")
        if a.size > 1 and np.any(np.abs(np.roots(a)) >= 1.0):
            raise ValueError(f"denominator {a.tolist()} has roots on or outside the unit circle: "
                             f"the prefilter must be stable")
        u = signal.lfilter(b, a, self.u, axis=0) if inputs else self.u
        y = signal.lfilter(b, a, self.y, axis=0) if outputs else self.y
        return self._replace(u, y)

    def split(self, fraction: float = 0.5) -> tuple[IdData, IdData]:
        """(estimation, validation): the first ``fraction`` of the samples and the rest.

        Examples
        --------
        >>> est, val = IdData(np.zeros(10), np.zeros(10), 1.0).split(0.7)
        >>> est.n_samples, val.n_samples
        (7, 3)
        """
        if not 0 < fraction < 1:
            raise ValueError(f"fraction must be between 0 and 1, got {fraction!r}")
        k = int(round(fraction * self.n_samples))
        if k < 1 or k >= self.n_samples:
            raise ValueError(f"fraction {fraction} of {self.n_samples} samples leaves a part empty")
        return self[:k], self[k:]

    def select(self, inputs: Sequence[str] | None = None,
               outputs: Sequence[str] | None = None) -> IdData:
        """The channels named (default all), in the order given.

        Examples
        --------
        >>> d = IdData(np.zeros((5, 2)), np.zeros(5), 1.0, ["a", "b"], ["y"])
        >>> d.select(inputs=["b"]).input_names
        ('b',)
        """
        ii = self._indices(self.input_names, inputs, "inputs")
        oi = self._indices(self.output_names, outputs, "outputs")
        inames = [self.input_names[i] for i in ii]
        onames = [self.output_names[i] for i in oi]
        units = {k: v for k, v in self.units.items() if k in inames or k in onames}
        return IdData(self.u[:, ii], self.y[:, oi], self.dt, inames, onames, units)

    @staticmethod
    def _indices(names: tuple[str, ...], wanted: Sequence[str] | None, what: str) -> list[int]:
        if wanted is None:
            return list(range(len(names)))
        if isinstance(wanted, str):
            wanted = [wanted]
        missing = [w for w in wanted if w not in names]
        if missing:
            raise ValueError(f"{what} names unknown channels {missing}; available: {list(names)}")
        return [names.index(w) for w in wanted]

    @classmethod
    def from_run(
        cls,
        run: Any,
        input_stream: str = "actuators",
        output_stream: str = "sensors",
        *,
        input_columns: Sequence[str] | None = None,
        output_columns: Sequence[str] | None = None,
    ) -> IdData:
        """Build from two streams of a run file (``labrig.open_run(path)``, or an open h5py file).

        A stream is ``/streams/<name>/data``: a (samples x channels) dataset whose attributes give
        the channel names (``channels``), their units (``units``) and ``sample_rate_hz``. Both
        streams must have the same rate; the longer one is cut to the shorter.

        Parameters
        ----------
        run
            the run (as returned by ``labrig.open_run``) or an h5py file/group.
        input_stream, output_stream
            stream names (default ``"actuators"``, ``"sensors"``).
        input_columns, output_columns
            channel names to take (default all).

        Examples
        --------
        >>> data = IdData.from_run(labrig.open_run("runs/beam-identify.h5"),
        ...                        input_columns=["act1", "act2"])  # doctest: +SKIP
        """
        u, uch, uun, ufs = _read_stream(run, input_stream, "input_stream")
        y, ych, yun, yfs = _read_stream(run, output_stream, "output_stream")
        if not np.isclose(ufs, yfs, rtol=1e-9):
            raise ValueError(f"streams {input_stream!r} ({ufs:g} Hz) and {output_stream!r} "
                             f"({yfs:g} Hz) have different sample rates")
        ui = cls._indices(uch, input_columns, "input_columns")
        yi = cls._indices(ych, output_columns, "output_columns")
        n = min(u.shape[0], y.shape[0])
        units = {uch[i]: uun[i] for i in ui}
        units.update({ych[i]: yun[i] for i in yi})
        return cls(u[:n][:, ui], y[:n][:, yi], 1.0 / ufs, [uch[i] for i in ui],
                   [ych[i] for i in yi], units)


def _text_list(value: Any) -> tuple[str, ...]:
    if isinstance(value, (str, bytes)):
        value = [value]
    return tuple(v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(value).ravel())


def _read_stream(run: Any, name: str, argument: str):
    """(data (n, k), channel names, units, sample rate) of stream ``name`` of ``run``.

    ``run`` is a :class:`labrig.store.RunFile` (its ``streams`` mapping holds objects with
    ``data``, ``channels``, ``units``, ``sample_rate_hz``) or an h5py file/group holding
    ``streams/<name>/data`` with those attributes.
    """
    streams = getattr(run, "streams", None)
    if isinstance(streams, Mapping):
        if name not in streams:
            raise ValueError(f"{argument}: the run has no stream {name!r}; it has "
                             f"{sorted(streams)}")
        stream = streams[name]
        data = np.asarray(stream.data, dtype=float)
        chans, units = _text_list(stream.channels), _text_list(stream.units)
        fs = float(stream.sample_rate_hz)
    else:
        key = f"streams/{name}/data"
        try:
            dset = run[key]
        except (KeyError, TypeError):
            where = getattr(getattr(run, "file", None), "filename", repr(run))
            raise ValueError(f"{argument}: {where} has no dataset /{key}") from None
        data = np.asarray(dset[()], dtype=float)
        attrs = dset.attrs
        missing = [a for a in ("channels", "units", "sample_rate_hz") if a not in attrs]
        if missing:
            raise ValueError(f"{argument}: /{key} in {dset.file.filename} lacks the attributes "
                             f"{missing}")
        chans, units = _text_list(attrs["channels"]), _text_list(attrs["units"])
        fs = float(np.asarray(attrs["sample_rate_hz"]))
    if data.ndim != 2 or len(chans) != data.shape[1] or len(units) != data.shape[1]:
        raise ValueError(f"{argument}: stream {name!r} has data of shape {data.shape}, channels "
                         f"{list(chans)} and units {list(units)}; expected one name and one unit "
                         f"per column")
    return data, chans, units, fs
