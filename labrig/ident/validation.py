"""Model validation: fit on a record, residual tests, and frequency response against Welch.

``compare`` follows MATLAB's ``compare`` (simulation or one-step prediction, initial state
estimated on the record); ``residual_test`` follows Ljung (1999), "System Identification: Theory
for the User", section 16.6 (whiteness of the residuals and their independence of past inputs);
``frequency_check`` sets the model's frequency response against the H1 estimate from Welch
averaged cross-spectra (Bendat & Piersol, 2010, "Random Data", ch. 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from scipy import linalg, signal, stats

from labrig.ident._filter import ModalFilter
from labrig.ident.data import IdData

__all__ = ["CompareResult", "FrequencyCheck", "ResidualTest", "compare", "frequency_check",
           "predict", "residual_test"]


def _model_parts(model, data: IdData, K):
    """(A, B, C, D, K) of a model, its columns ordered as ``data``'s channels."""
    sys = getattr(model, "sys", model)
    if K is None:
        K = getattr(model, "K", None)
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"model must be a control.StateSpace or an estimation result, got "
                        f"{type(model).__name__}")
    if not sys.isdtime(strict=True):
        raise ValueError("model must be discrete (dt > 0); discretise it with control.c2d first")
    if not np.isclose(sys.dt, data.dt, rtol=1e-6):
        raise ValueError(f"model dt = {sys.dt:g} s differs from data dt = {data.dt:g} s")
    if sys.ninputs != data.n_inputs or sys.noutputs != data.n_outputs:
        raise ValueError(f"model has {sys.ninputs} inputs and {sys.noutputs} outputs, data has "
                         f"{data.n_inputs} and {data.n_outputs}")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    ins, outs = list(sys.input_labels), list(sys.output_labels)
    if set(ins) == set(data.input_names):
        order = [ins.index(n) for n in data.input_names]
        B, D = B[:, order], D[:, order]
    if set(outs) == set(data.output_names):
        order = [outs.index(n) for n in data.output_names]
        C, D = C[order], D[order]
        if K is not None:
            K = np.asarray(K, dtype=float)[:, order]
    if K is not None:
        K = np.asarray(K, dtype=float)
        if K.shape != (A.shape[0], C.shape[0]):
            raise ValueError(f"K must be ({A.shape[0]}, {C.shape[0]}), got {K.shape}")
    return A, B, C, D, K


def _run(A, B, C, D, K, data: IdData, x0):
    """Outputs of the simulator (K None) or one-step predictor, with x0 fitted when asked."""
    u, y = data.u, data.y
    nx = A.shape[0]
    if K is None:
        F, forcing = A, u @ B.T
    else:
        F, forcing = A - K @ C, u @ (B - K @ D).T + y @ K.T
    if nx == 0:
        return u @ D.T, np.zeros(0)
    mf = ModalFilter(F, C)
    if mf.spectral_radius >= 1.0 and K is not None:
        raise ValueError("the predictor A - K C is unstable; one-step prediction is not defined")
    with np.errstate(over="ignore", invalid="ignore"):
        zero = mf.states(forcing, np.zeros(nx)) @ C.T + u @ D.T
    if isinstance(x0, str):
        if x0 not in ("zero", "estimate"):
            raise ValueError(f"x0 must be 'estimate', 'zero' or an array, got {x0!r}")
        if x0 == "zero" or not np.all(np.isfinite(zero)):
            # an unstable model whose simulation overflows keeps x0 = 0 (its fit is -inf)
            return zero, np.zeros(nx)
        free = mf.initial_responses(data.n_samples)  # (ny, N, nx)
        regressor = free.transpose(1, 0, 2).reshape(-1, nx)
        scale = 1.0 / np.where(y.std(axis=0) > 0, y.std(axis=0), 1.0)
        w = np.tile(scale, data.n_samples)
        x0v = linalg.lstsq(regressor * w[:, None], (y - zero).reshape(-1) * w,
                           check_finite=False)[0]
        return zero + np.einsum("onm,m->no", free, x0v), x0v
    x0v = np.asarray(x0, dtype=float).reshape(-1)
    if x0v.size != nx:
        raise ValueError(f"x0 must have {nx} entries, got {x0v.size}")
    return zero + mf.states(np.zeros_like(forcing), x0v) @ C.T, x0v


@dataclass(frozen=True)
class CompareResult:
    """Result of :func:`compare`.

    Attributes
    ----------
    fit_percent
        (ny,) ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` per output.
    y_hat
        (n_samples, ny) simulated (or predicted) outputs.
    x0
        (nx,) initial state used.
    output_names
        names of the outputs.
    """

    fit_percent: np.ndarray
    y_hat: np.ndarray
    x0: np.ndarray
    output_names: tuple[str, ...]

    def as_dict(self) -> dict[str, float]:
        """Fit percent by output name."""
        return {n: float(f) for n, f in zip(self.output_names, self.fit_percent, strict=True)}


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """(ny,) normalised root-mean-square fit ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.

    A prediction that overflowed (an unstable model) has fit ``-inf``.

    Examples
    --------
    >>> fit_percent(np.array([[0.0], [2.0]]), np.array([[0.5], [1.5]])).round(3).tolist()
    [50.0]
    """
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    y_hat = np.asarray(y_hat, dtype=float).reshape(len(y_hat), -1)
    with np.errstate(over="ignore", invalid="ignore"):
        num = np.linalg.norm(y - y_hat, axis=0)
    num = np.where(np.isfinite(num), num, np.inf)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.where(den > 0, den, np.nan))


def compare(model, data: IdData, *, x0="estimate", prediction: bool = False,
            K: np.ndarray | None = None) -> CompareResult:
    """Fit of ``model`` on ``data``, as MATLAB's ``compare``: the initial state is estimated.

    Parameters
    ----------
    model
        discrete ``control.StateSpace`` (same dt as the data) or a result of
        :func:`~labrig.ident.pem` / :func:`~labrig.ident.n4sid` (its ``.sys`` and ``.K``).
        Channels are matched by name when the names agree, else by position.
    data
        validation record.
    x0
        ``"estimate"`` (least squares on this record), ``"zero"``, or an (nx,) array.
    prediction
        one-step-ahead prediction with the innovations gain instead of simulation.
    K
        (nx, ny) innovations gain for ``prediction`` (default: the model's ``.K``).

    Returns
    -------
    CompareResult
        A :class:`CompareResult`.

    Examples
    --------
    >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    >>> u = np.random.default_rng(0).normal(size=(500, 1))
    >>> y = control.forced_response(sys, U=u.T, X0=[1.0, -2.0]).outputs
    >>> r = compare(sys, IdData(u, y, 1.0))
    >>> r.x0.round(6).tolist(), r.fit_percent.round(6).tolist()
    ([1.0, -2.0], [100.0])
    """
    if not isinstance(data, IdData):
        raise TypeError(f"data must be an IdData, got {type(data).__name__}")
    A, B, C, D, Km = _model_parts(model, data, K)
    if prediction and Km is None:
        raise ValueError("prediction=True needs an innovations gain: pass K or a PEM result")
    y_hat, x0v = _run(A, B, C, D, Km if prediction else None, data, x0)
    return CompareResult(fit_percent(data.y, y_hat), y_hat, x0v, data.output_names)


def predict(model, data: IdData, *, K: np.ndarray | None = None, x0="estimate") -> np.ndarray:
    """(n_samples, ny) one-step-ahead predictions ``yhat(t | t-1)`` (simulation when K is zero).

    Examples
    --------
    >>> sys = control.ss([[0.5]], [[1.0]], [[1.0]], 0, 1.0)
    >>> data = IdData([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 1.0)
    >>> predict(sys, data, K=np.array([[0.5]]), x0="zero")[:, 0].tolist()
    [0.0, 1.0, 0.5]
    """
    A, B, C, D, Km = _model_parts(model, data, K)
    return _run(A, B, C, D, Km, data, x0)[0]


@dataclass(frozen=True)
class ResidualTest:
    """Result of :func:`residual_test`.

    Attributes
    ----------
    residuals
        (n_samples, ny) prediction errors.
    lags
        (max_lag + 1,) lags 0..max_lag of ``autocorrelation``.
    autocorrelation
        (ny, max_lag + 1) normalised autocorrelation of each residual.
    cross_lags
        (2 max_lag + 1,) lags -max_lag..max_lag; lag k pairs e(t) with u(t - k).
    cross_correlation
        (ny, nu, 2 max_lag + 1) normalised cross-correlation with the inputs.
    band
        half-width of the per-lag confidence band, ``z / sqrt(N)``.
    whiteness_statistic, whiteness_threshold
        (ny,) ``N sum_{k=1..M} r_e(k)^2`` and its
        chi-square(M) quantile.
    independence_statistic, independence_threshold
        (ny, nu) ``N r^T (lambda R_u)^-1 r`` over
        the 2M + 1 lags and its chi-square(2M + 1) quantile.
    confidence
        level of the tests (e.g. 0.99).
    """

    residuals: np.ndarray
    lags: np.ndarray
    autocorrelation: np.ndarray
    cross_lags: np.ndarray
    cross_correlation: np.ndarray
    band: float
    whiteness_statistic: np.ndarray
    whiteness_threshold: float
    independence_statistic: np.ndarray
    independence_threshold: float
    confidence: float

    @property
    def white(self) -> np.ndarray:
        """(ny,) whether each residual passes the whiteness test."""
        return self.whiteness_statistic <= self.whiteness_threshold

    @property
    def independent(self) -> np.ndarray:
        """(ny, nu) whether each residual passes the test of independence from each input."""
        return self.independence_statistic <= self.independence_threshold

    @property
    def passed(self) -> bool:
        """Both tests passed for every output and input."""
        return bool(np.all(self.white) and np.all(self.independent))

    def fraction_outside_band(self) -> tuple[float, float]:
        """(auto, cross): fraction of lags whose correlation leaves the per-lag band."""
        auto = float(np.mean(np.abs(self.autocorrelation[:, 1:]) > self.band))
        cross = float(np.mean(np.abs(self.cross_correlation) > self.band))
        return auto, cross


def _xcov(a: np.ndarray, b: np.ndarray, max_lag: int) -> np.ndarray:
    """(2 max_lag + 1,) biased covariance (1/N) sum a(t) b(t - k), k = -max_lag..max_lag."""
    n = a.size
    size = int(2 ** np.ceil(np.log2(2 * n)))
    full = np.fft.irfft(np.fft.rfft(a, size) * np.conj(np.fft.rfft(b, size)), size) / n
    return np.concatenate([full[-max_lag:], full[: max_lag + 1]]) if max_lag else full[:1]


def residual_test(model, data: IdData, *, K: np.ndarray | None = None, max_lag: int = 25,
                  confidence: float = 0.99, x0="estimate") -> ResidualTest:
    """Whiteness and input-independence tests of the one-step prediction errors on ``data``.

    With ``K`` zero (an output-error model) the residuals are the simulation errors. The
    per-lag band is ``z / sqrt(N)`` with ``z`` the two-sided normal quantile of ``confidence``;
    the pass/fail decision uses the portmanteau statistics (Ljung 1999, eqs. 16.56-16.59), which
    keep their level whatever the number of lags, and whose cross-correlation test accounts for
    the input's own correlation.

    Parameters
    ----------
    model
        model or estimation result (see :func:`compare`).
    data
        record to test on (normally the validation record).
    K
        innovations gain (default: the model's ``.K``, else none).
    max_lag
        largest lag M, at least 1.
    confidence
        test level, 0 < confidence < 1 (default 0.99).
    x0
        initial state, as in :func:`compare`.

    Returns
    -------
    ResidualTest
        A :class:`ResidualTest`; ``.passed`` is the verdict.

    Examples
    --------
    >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(2000, 1))
    >>> y = control.forced_response(sys, U=u.T).outputs + 0.01 * rng.normal(size=2000)
    >>> residual_test(sys, IdData(u, y, 1.0), K=np.zeros((2, 1))).passed
    True
    """
    if not isinstance(data, IdData):
        raise TypeError(f"data must be an IdData, got {type(data).__name__}")
    if isinstance(max_lag, bool) or not isinstance(max_lag, (int, np.integer)) or max_lag < 1:
        raise ValueError(f"max_lag must be an integer >= 1, got {max_lag!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be between 0 and 1, got {confidence!r}")
    if data.n_samples < 4 * max_lag:
        raise ValueError(f"data has {data.n_samples} samples, too few for max_lag = {max_lag}")
    A, B, C, D, Km = _model_parts(model, data, K)
    e = data.y - _run(A, B, C, D, Km, data, x0)[0]
    n, ny, nu = data.n_samples, data.n_outputs, data.n_inputs
    e0 = e - e.mean(axis=0)
    u0 = data.u - data.u.mean(axis=0)
    lags = np.arange(max_lag + 1)
    cross_lags = np.arange(-max_lag, max_lag + 1)
    auto = np.empty((ny, max_lag + 1))
    cross = np.empty((ny, nu, 2 * max_lag + 1))
    q_white = np.empty(ny)
    q_ind = np.empty((ny, nu))
    u_cov = [_xcov(u0[:, j], u0[:, j], 2 * max_lag)[2 * max_lag:] for j in range(nu)]
    for o in range(ny):
        r_e = _xcov(e0[:, o], e0[:, o], max_lag)[max_lag:]
        lam = r_e[0] if r_e[0] > 0 else 1.0
        auto[o] = r_e / lam
        q_white[o] = n * np.sum(auto[o, 1:] ** 2)
        for j in range(nu):
            r_eu = _xcov(e0[:, o], u0[:, j], max_lag)
            ru0 = u_cov[j][0] if u_cov[j][0] > 0 else 1.0
            cross[o, j] = r_eu / np.sqrt(lam * ru0)
            toeplitz = linalg.toeplitz(u_cov[j][: 2 * max_lag + 1])
            sol = linalg.lstsq(lam * toeplitz, r_eu, check_finite=False)[0]
            q_ind[o, j] = n * float(r_eu @ sol)
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    return ResidualTest(
        residuals=e, lags=lags, autocorrelation=auto, cross_lags=cross_lags,
        cross_correlation=cross, band=z / np.sqrt(n),
        whiteness_statistic=q_white,
        whiteness_threshold=float(stats.chi2.ppf(confidence, max_lag)),
        independence_statistic=q_ind,
        independence_threshold=float(stats.chi2.ppf(confidence, 2 * max_lag + 1)),
        confidence=float(confidence),
    )


@dataclass(frozen=True)
class FrequencyCheck:
    """Result of :func:`frequency_check`.

    Attributes
    ----------
    frequencies_hz
        (nf,) frequencies of the Welch estimate.
    model
        (ny, nu, nf) complex frequency response of the model.
    estimate
        (ny, nu, nf) complex H1 estimate ``S_yu S_uu^-1`` from the data (NaN where the
        inputs' cross-spectral matrix is singular: frequencies the inputs do not excite).
    coherence
        (ny, nf) multiple coherence of each output with all inputs (0 where not
        excited).
    """

    frequencies_hz: np.ndarray
    model: np.ndarray
    estimate: np.ndarray
    coherence: np.ndarray

    def relative_error(self, band_hz: tuple[float, float] | None = None,
                       min_coherence: float = 0.9) -> np.ndarray:
        """(ny, nu) median of ``|H_model - H_est| / |H_est|`` over frequencies in ``band_hz`` where
        the output's coherence is at least ``min_coherence`` (NaN where none qualifies)."""
        f = self.frequencies_hz
        sel = np.ones(f.size, dtype=bool)
        if band_hz is not None:
            sel &= (f >= band_hz[0]) & (f <= band_hz[1])
        ny, nu = self.model.shape[:2]
        out = np.full((ny, nu), np.nan)
        for o in range(ny):
            ok = sel & (self.coherence[o] >= min_coherence)
            if not ok.any():
                continue
            for j in range(nu):
                est = self.estimate[o, j, ok]
                err = np.abs(self.model[o, j, ok] - est) / np.maximum(np.abs(est), 1e-300)
                out[o, j] = float(np.median(err))
        return out


def frequency_response(sys: control.StateSpace, frequencies_hz: np.ndarray) -> np.ndarray:
    """(ny, nu, nf) complex response of a discrete or continuous ``sys`` at ``frequencies_hz``.

    Examples
    --------
    >>> s = control.ss([[-1.0]], [[1.0]], [[1.0]], 0)
    >>> complex(frequency_response(s, np.array([0.0]))[0, 0, 0])
    (1+0j)
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    w = 2 * np.pi * np.asarray(frequencies_hz, dtype=float)
    pts = np.exp(1j * w * sys.dt) if sys.isdtime(strict=True) else 1j * w
    out = np.empty((C.shape[0], B.shape[1], w.size), dtype=complex)
    eye = np.eye(A.shape[0])
    for k, z in enumerate(pts):
        out[:, :, k] = C @ np.linalg.solve(z * eye - A, B) + D if A.size else D
    return out


def frequency_check(model, data: IdData, *, nperseg: int | None = None,
                    noverlap: int | None = None, window: str = "hann") -> FrequencyCheck:
    """The model's frequency response against the Welch H1 estimate from the same ``data``.

    Parameters
    ----------
    model
        model or estimation result (see :func:`compare`).
    data
        record with enough excitation (all inputs at once for a MIMO estimate).
    nperseg
        Welch segment length (default ``min(N // 8, 4096)``, at least 64); for periodic
        excitation, a multiple of the period avoids leakage.
    noverlap
        samples shared by consecutive segments (default half a segment); with
        periodic data, ``nperseg`` = the period, ``noverlap=0`` and ``window="boxcar"``
        give leakage-free spectra at the excited lines.
    window
        Welch window.

    Returns
    -------
    FrequencyCheck
        A :class:`FrequencyCheck`.

    Examples
    --------
    >>> sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(2000, 1))
    >>> y = control.forced_response(sys, U=u.T).outputs + 0.01 * rng.normal(size=2000)
    >>> fc = frequency_check(sys, IdData(u, y, 1.0), nperseg=256)
    >>> fc.estimate.shape, bool(fc.relative_error()[0, 0] < 0.01)
    ((1, 1, 129), True)
    """
    if not isinstance(data, IdData):
        raise TypeError(f"data must be an IdData, got {type(data).__name__}")
    A, B, C, D, _ = _model_parts(model, data, None)
    n = data.n_samples
    if nperseg is None:
        nperseg = max(64, min(n // 8, 4096))
    if nperseg > n:
        raise ValueError(f"nperseg = {nperseg} exceeds the {n} samples of the data")
    fs = data.sample_rate_hz
    u = data.u - data.u.mean(axis=0)
    y = data.y - data.y.mean(axis=0)
    nu, ny = data.n_inputs, data.n_outputs

    def csd(a, b):
        return signal.csd(a, b, fs=fs, window=window, nperseg=nperseg, noverlap=noverlap,
                          detrend=False)

    f, _ = csd(u[:, 0], u[:, 0])
    s_uu = np.empty((f.size, nu, nu), dtype=complex)
    for j in range(nu):
        for k in range(nu):
            s_uu[:, j, k] = csd(u[:, j], u[:, k])[1]
    s_uy = np.empty((f.size, nu, ny), dtype=complex)
    s_yy = np.empty((f.size, ny))
    for o in range(ny):
        s_yy[:, o] = np.real(csd(y[:, o], y[:, o])[1])
        for j in range(nu):
            s_uy[:, j, o] = csd(u[:, j], y[:, o])[1]
    eig = np.linalg.eigvalsh(s_uu)
    excited = eig[:, 0] > 1e-9 * eig[:, -1].max()
    h_t = np.full((f.size, nu, ny), np.nan, dtype=complex)  # S_uu^-1 S_uy = H^T
    h_t[excited] = np.linalg.solve(s_uu[excited], s_uy[excited])
    estimate = np.transpose(h_t, (2, 1, 0))
    explained = np.zeros((f.size, ny))
    explained[excited] = np.real(np.einsum("fjo,fjo->fo", np.conj(s_uy[excited]), h_t[excited]))
    coherence = (explained / np.where(s_yy > 0, s_yy, np.inf)).T
    sys = control.ss(A, B, C, D, data.dt)
    return FrequencyCheck(f, frequency_response(sys, f), estimate, np.clip(coherence, 0, 1))
