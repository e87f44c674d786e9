"""Telemetry to numbers: the CSV sink the telemetry consumer writes into, its reader, and the run metrics.

A run's telemetry is a float array of shape ``(rows, N_COLS)`` in the column order of
:data:`mwomr.firmware.rt.telemetry.COLUMNS`. Everything here works on such arrays and returns SI units; the
conversion to mm and degrees happens only where people read the numbers (plots and report).

Definitions used by :func:`compute_metrics`
-------------------------------------------
* **Error** ``e = Q - Q_r`` per axis. The firmware logs it (``ex_m``, ``ey_m``, ``epsi_rad``) from its
  dead-reckoned pose: that is what the paper's figures show, since the paper also measured by dead reckoning.
  The ``truth`` block recomputes it from the plant's true pose.
* **Peak** is the signed error of largest magnitude (the paper quotes signed peaks, e.g. -0.3 deg).
* **Last half** of a run is every row with ``t_s >= t_first + (t_last - t_first) / 2``. Selecting by time
  rather than by row count keeps the window right when telemetry rows were dropped.
* **Control total variation** is, per wheel, ``sum(|diff(duty)|)`` divided by the time the differences span,
  ``t_last - t_first`` [s], then averaged over the four wheels [1/s].
* **Faulted runs.** The peak and steady-state errors (dead-reckoned and true) are computed over the rows before
  the first FAULT only (``errors_window`` says which rows): after a FAULT the duties are zero and the pose is
  frozen, so those rows say nothing about tracking. ``faulted`` and ``fault_t_s`` mark such a run.
* A metric that cannot be computed (no rows, or no finite sample) is ``None``, so that ``metrics.json``
  stays strict JSON (``NaN`` is not JSON).
* **Long runs** (:func:`metrics_from_files`): the same figures from the telemetry files in bounded memory, two
  passes over chunks; equal to :func:`compute_metrics` to the last few bits (summation order).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

from ...firmware.rt.loop import F_SATURATED  # the ``flags`` column's bit: the output was saturated this cycle
from ...firmware.rt.telemetry import (COL, COLUMNS, N_COLS, TRUTH_COLUMNS,  # noqa: F401 - the writer lives with
                                      TelemetryCsvWriter, iter_binary)  # the ring

_AXES = ("x_m", "y_m", "psi_rad")
_DUTY_COLS = tuple(COL[f"duty{i}"] for i in range(1, 5))
_W_COLS = tuple(COL[f"w{i}_rad_s"] for i in range(1, 5))
_TRUE_W_COLS = tuple(COL[f"true_w{i}_rad_s"] for i in range(1, 5))

def read_telemetry_csv(path: str | Path) -> np.ndarray:
    """Read a telemetry CSV written by :class:`TelemetryCsvWriter`.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    numpy.ndarray
        Float array of shape ``(rows, N_COLS)`` in ``COLUMNS`` order (``(0, N_COLS)`` for a header-only file).

    Raises
    ------
    ValueError
        If the header is not ``COLUMNS`` (the message names the first column that differs), or a row does
        not have ``N_COLS`` values.
    """
    chunks = list(iter_csv(path, None))
    if not chunks:
        return np.empty((0, N_COLS), dtype=float)
    return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)


def _csv_columns(path: Path, header: str) -> tuple[int, ...]:
    """The COLUMNS index of each column of a telemetry CSV header: every column, or every column but the true_*
    ones (a run without ground truth)."""
    names = tuple(header.split(",")) if header else ()
    if names != COLUMNS and names != tuple(c for c in COLUMNS if c not in TRUTH_COLUMNS):
        raise ValueError(f"{path}: telemetry header does not match COLUMNS: {_header_difference(names)}")
    return tuple(COL[c] for c in names)


def iter_csv(path: str | Path, chunk_rows: int | None = 65536) -> Iterator[np.ndarray]:
    """A telemetry CSV in chunks of at most ``chunk_rows`` rows (None: one chunk), each ``(rows, N_COLS)`` with
    NaN in the truth columns a run without ground truth left out."""
    path = Path(path)
    with open(path, encoding="ascii", newline="") as f:
        idx = _csv_columns(path, f.readline().rstrip("\r\n"))
        while True:
            lines = f.readlines() if chunk_rows is None else [ln for ln in (f.readline() for _ in range(chunk_rows))
                                                               if ln]
            lines = [ln for ln in lines if ln.strip()]
            if not lines:
                return
            try:
                part = np.loadtxt(lines, delimiter=",", dtype=float, ndmin=2)
            except ValueError as exc:
                raise ValueError(f"{path}: bad telemetry row ({exc}); every row needs {len(idx)} numbers") from None
            if part.shape[1] != len(idx):
                raise ValueError(f"{path}: telemetry rows have {part.shape[1]} values: expected {len(idx)}")
            if len(idx) == N_COLS:
                yield part
            else:
                full = np.full((part.shape[0], N_COLS), np.nan)
                full[:, idx] = part
                yield full
            if chunk_rows is None:
                return


def iter_telemetry(paths: Iterable[str | Path], chunk_rows: int = 65536) -> Iterator[np.ndarray]:
    """The rows of telemetry files (CSV or binary segments, oldest first) in ``(rows, N_COLS)`` chunks."""
    for p in paths:
        p = Path(p)
        if p.suffix == ".bin":
            for columns, a in iter_binary(p, chunk_rows):
                if columns != COLUMNS:
                    raise ValueError(f"{p}: binary telemetry columns do not match COLUMNS")
                yield np.frombuffer(a, dtype=np.float64).reshape(-1, N_COLS)
        else:
            yield from iter_csv(p, chunk_rows)


def read_telemetry(paths: Iterable[str | Path]) -> np.ndarray:
    """Every row of telemetry files (CSV or binary segments, oldest first), as one array."""
    chunks = list(iter_telemetry(paths))
    return np.concatenate(chunks) if chunks else np.empty((0, N_COLS))


def _header_difference(names: tuple[str, ...]) -> str:
    for i, (got, want) in enumerate(zip(names, COLUMNS)):
        if got != want:
            return f"column {i} is {got!r}, expected {want!r}"
    if len(names) != len(COLUMNS):
        return f"{len(names)} columns, expected {len(COLUMNS)}"
    return "identical"  # pragma: no cover - only reached when the caller found a difference


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi].

    ``pi - mod(pi - a, 2 pi)`` maps -pi to +pi, so the interval is closed on the side the firmware uses.
    """
    a = np.asarray(angle_rad, dtype=float)
    out = math.pi - np.mod(math.pi - a, 2.0 * math.pi)
    # np.mod can round a tiny negative remainder up to exactly 2*pi, which would give -pi: fold it back.
    return np.where(out <= -math.pi, out + 2.0 * math.pi, out)


# --- metrics ---------------------------------------------------------------------------------------------


def _opt(x: float | np.floating) -> float | None:
    """A plain float, or None where the value is not finite (strict JSON has no NaN)."""
    v = float(x)
    return v if math.isfinite(v) else None


def _signed_peak(t_s: np.ndarray, e: np.ndarray) -> tuple[float | None, float | None]:
    """(signed value, time) of the largest |e| over the finite samples; the first occurrence wins ties."""
    ok = np.isfinite(e)
    if not ok.any():
        return None, None
    idx = np.flatnonzero(ok)[int(np.argmax(np.abs(e[ok])))]
    return float(e[idx]), _opt(t_s[idx])


def _rms(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(np.square(e)))) if e.size else None


def _mean(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    return float(np.mean(e)) if e.size else None


def _last_half(t_s: np.ndarray) -> np.ndarray:
    """Boolean mask of the rows in the last half of the run, by time."""
    if t_s.size == 0:
        return np.zeros(0, dtype=bool)
    t0, t1 = float(t_s[0]), float(t_s[-1])
    return t_s >= t0 + 0.5 * (t1 - t0)


def _error_block(t_s: np.ndarray, ex: np.ndarray, ey: np.ndarray, epsi: np.ndarray) -> dict[str, Any]:
    """Peak, steady-state RMS and mean per axis, and the steady-state Euclidean position RMS."""
    half = _last_half(t_s)
    peak: dict[str, float | None] = {}
    peak_t: dict[str, float | None] = {}
    for axis, e in zip(_AXES, (ex, ey, epsi)):
        peak[axis], peak_t[axis] = _signed_peak(t_s, e)
    return {
        "peak": peak,
        "peak_time_s": peak_t,
        "steady_state_rms": {axis: _rms(e[half]) for axis, e in zip(_AXES, (ex, ey, epsi))},
        "steady_state_mean": {axis: _mean(e[half]) for axis, e in zip(_AXES, (ex, ey, epsi))},
        # sqrt(mean(ex^2 + ey^2)): the RMS of the distance to the reference point.
        "steady_state_position_rms_m": _rms(np.hypot(ex[half], ey[half])),
    }


def _control_tv_per_s(tel: np.ndarray) -> float | None:
    if tel.shape[0] < 2:
        return None
    span_s = float(tel[-1, COL["t_s"]] - tel[0, COL["t_s"]])
    if not (span_s > 0.0 and math.isfinite(span_s)):
        return None
    duties = tel[:, _DUTY_COLS]
    tv_per_wheel = np.nansum(np.abs(np.diff(duties, axis=0)), axis=0)
    return float(np.mean(tv_per_wheel)) / span_s


def _saturated_fraction(tel: np.ndarray) -> float | None:
    if tel.shape[0] == 0:
        return None
    flags = np.nan_to_num(tel[:, COL["flags"]], nan=0.0).astype(np.int64)
    return float(np.count_nonzero(flags & F_SATURATED)) / int(tel.shape[0])


def _truth_block(tel: np.ndarray) -> dict[str, Any] | None:
    """Errors against the true pose, dead-reckoning drift and wheel-speed estimation error; None without truth."""
    tx, ty, tpsi = (tel[:, COL[c]] for c in ("true_x_m", "true_y_m", "true_psi_rad"))
    if not (np.isfinite(tx).any() or np.isfinite(ty).any() or np.isfinite(tpsi).any()):
        return None
    t_s = tel[:, COL["t_s"]]
    ex = tx - tel[:, COL["xr_m"]]
    ey = ty - tel[:, COL["yr_m"]]
    # psi_r grows without bound on the circle: the raw difference must be wrapped (NOTES, point 10).
    epsi = wrap_angle(tpsi - tel[:, COL["psir_rad"]])
    block = _error_block(t_s, ex, ey, epsi)

    drift = np.hypot(tel[:, COL["x_m"]] - tx, tel[:, COL["y_m"]] - ty)
    finite = np.flatnonzero(np.isfinite(drift))
    block["dead_reckoning_drift_m"] = float(drift[finite[-1]]) if finite.size else None

    w_err = tel[:, _W_COLS] - tel[:, _TRUE_W_COLS]
    block["wheel_speed_rms_error_rad_s"] = _rms(w_err.ravel())
    return block


def _plain(value: Any) -> Any:
    """Make a meta value JSON-serialisable: numpy scalars and arrays to Python, paths to str."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float):
        return _opt(value)
    if isinstance(value, Path):
        return str(value)
    return value


def compute_metrics(tel: np.ndarray, meta: Mapping[str, Any], before_fault: bool = True) -> dict[str, Any]:
    """Metrics of one run, in SI units, ready for ``json.dump``.

    Parameters
    ----------
    tel : numpy.ndarray
        Telemetry, shape ``(rows, N_COLS)``, columns in ``COLUMNS`` order, rows in time order.
    meta : Mapping
        What the run was: ``scenario``, ``controller``, ``hal``, ``seed``, ``duration_s``, ``period_s``,
        ``cycles``, ``overruns``, ``telemetry_rows``, ``telemetry_dropped``, ``final_state``, and any further
        keys. All of them are copied into the result unchanged (numpy scalars become Python numbers).
    before_fault : bool
        Peak and steady-state errors over the rows before the first FAULT (default, the project's rule); False
        takes every row (what the batch simulator streams, which cannot know a fault's time in advance).

    Returns
    -------
    dict
        ``errors`` first (:func:`error_summary`: the true-pose errors, then the dead-reckoned ones), ``meta``'s
        keys, plus

        ``t_first_s``, ``t_last_s`` : float
            Time of the first and last telemetry row [s].
        ``peak`` : {x_m, y_m, psi_rad}
            Signed error of largest magnitude per axis [m, m, rad]; ``peak_time_s`` gives when [s].
        ``steady_state_rms``, ``steady_state_mean`` : {x_m, y_m, psi_rad}
            RMS and mean of the error over the last half of the run.
        ``steady_state_position_rms_m`` : float
            RMS of the Euclidean position error over the last half [m].
        ``control_tv_per_s`` : float
            Mean over the four wheels of ``sum(|diff(duty)|)`` per second of run [1/s].
        ``saturated_fraction`` : float
            Fraction of rows with the saturated flag (bit 0 of ``flags``) set, in [0, 1].
        ``nonfinite_error_rows`` : int
            Rows where any logged error is NaN or infinite; the statistics skip those samples.
        ``truth`` : dict or None
            The same ``peak``, ``peak_time_s``, ``steady_state_rms``, ``steady_state_mean`` and
            ``steady_state_position_rms_m`` against the true pose, plus ``dead_reckoning_drift_m`` (final
            distance between the dead-reckoned and the true position [m]) and ``wheel_speed_rms_error_rad_s``
            (RMS of estimated minus true wheel speed over all wheels and rows [rad/s]); None when the truth
            columns are all NaN (a HAL that cannot see the plant).

    Raises
    ------
    ValueError
        If ``tel`` is not a 2-D array with ``N_COLS`` columns.
    """
    tel = np.asarray(tel, dtype=float)
    if tel.ndim != 2 or tel.shape[1] != N_COLS:
        raise ValueError(f"telemetry has shape {tel.shape}: expected (rows, N_COLS = {N_COLS})")
    all_rows = tel
    k_fault = first_fault_row(tel[:, COL["state"]]) if before_fault else None
    if k_fault is not None:
        tel = tel[:k_fault]

    # The summary comes first: the errors against the true pose, then the firmware's own (dead-reckoned) beside
    # them; filled in below, once both blocks exist.
    out: dict[str, Any] = {"errors": None}
    out.update({str(k): _plain(v) for k, v in meta.items()})
    t_s = tel[:, COL["t_s"]]
    ex, ey = tel[:, COL["ex_m"]], tel[:, COL["ey_m"]]
    # The firmware already wraps e_psi; wrapping again is idempotent and protects against a log that did not.
    epsi = wrap_angle(tel[:, COL["epsi_rad"]])
    # The time span of the telemetry: what "the start" and "the last half" of the run are measured in.
    t_all = all_rows[:, COL["t_s"]]
    out["t_first_s"] = _opt(t_all[0]) if t_all.size else None
    out["t_last_s"] = _opt(t_all[-1]) if t_all.size else None
    out.update(_error_block(t_s, ex, ey, epsi))
    out["errors_window"] = _window_note(t_s, k_fault, all_rows.shape[0])
    out["control_tv_per_s"] = _control_tv_per_s(all_rows)
    out["saturated_fraction"] = _saturated_fraction(all_rows)
    finite_rows = np.isfinite(ex) & np.isfinite(ey) & np.isfinite(epsi)
    out["nonfinite_error_rows"] = int(tel.shape[0] - np.count_nonzero(finite_rows))
    out["truth"] = _truth_block(tel)
    out["errors"] = error_summary(out)
    return out


_FAULT_STATE = 4.0  # firmware.safety.State.FAULT


def first_fault_row(state: np.ndarray) -> int | None:
    """Index of the first row in FAULT, or None."""
    hit = np.flatnonzero(state == _FAULT_STATE)
    return int(hit[0]) if hit.size else None


def _window_note(t_s: np.ndarray, k_fault: int | None, rows: int) -> dict[str, Any]:
    return {"rows": int(t_s.size), "of_rows": int(rows),
            "before_fault": k_fault is not None,
            "t_from_s": _opt(t_s[0]) if t_s.size else None, "t_to_s": _opt(t_s[-1]) if t_s.size else None,
            "note": ("peak and steady-state errors over the rows before the first FAULT only" if k_fault is not None
                     else "peak and steady-state errors over every row")}


#: Files with at most this many rows are read whole and given to :func:`compute_metrics` (bit for bit the
#: in-memory figures); longer ones are streamed.
WHOLE_FILE_ROWS = 300_000


def metrics_from_files(paths: Iterable[str | Path], meta: Mapping[str, Any],
                       chunk_rows: int = 65536) -> dict[str, Any]:
    """:func:`compute_metrics`' figures from telemetry files (oldest first), in bounded memory.

    Up to :data:`WHOLE_FILE_ROWS` rows the files are read whole (identical figures); beyond, two passes over
    chunks of ``chunk_rows``: the first finds the time span and the first FAULT, the second accumulates.
    """
    paths = [Path(p) for p in paths]
    n = 0
    k_fault = None
    t0 = t1 = None
    for chunk in iter_telemetry(paths, chunk_rows):
        if k_fault is None:
            kf = first_fault_row(chunk[:, COL["state"]])
            good = chunk if kf is None else chunk[:kf]
            if good.shape[0]:
                if t0 is None:
                    t0 = float(good[0, COL["t_s"]])
                t1 = float(good[-1, COL["t_s"]])
            if kf is not None:
                k_fault = n + kf
        n += chunk.shape[0]
    if n <= WHOLE_FILE_ROWS:
        return compute_metrics(read_telemetry(paths), meta)
    acc = _Stream(t0, t1, k_fault)
    for chunk in iter_telemetry(paths, chunk_rows):
        acc.add(chunk)
    out: dict[str, Any] = {"errors": None}
    out.update({str(k): _plain(v) for k, v in meta.items()})
    out.update(acc.result(n))
    out["errors"] = error_summary(out)
    return out


class _Stream:
    """The streamed accumulators of :func:`metrics_from_files` (the figures of compute_metrics, chunk by chunk)."""

    def __init__(self, t0: float | None, t1: float | None, k_fault: int | None) -> None:
        self.t0, self.t1, self.k_fault = t0, t1, k_fault
        self.t_mid = None if t0 is None or t1 is None else t0 + 0.5 * (t1 - t0)
        self.row = 0
        self.first_t: float | None = None  # [s] the first and last row's time
        self.last_t: float | None = None
        self.err = {"dr": _ErrAcc(), "truth": _ErrAcc()}
        self.tv = np.zeros(4)
        self.prev_duty: np.ndarray | None = None
        self.sat = 0
        self.nonfinite = 0
        self.window_rows = 0
        self.truth_seen = False
        self.drift: float | None = None  # [m] the last finite dead-reckoning drift
        self.w_sq = 0.0
        self.w_n = 0

    def add(self, chunk: np.ndarray) -> None:
        c = chunk
        if c.shape[0] == 0:
            return
        t = c[:, COL["t_s"]]
        if self.first_t is None:
            self.first_t = float(t[0])
        self.last_t = float(t[-1])
        duty = c[:, _DUTY_COLS]
        d = np.abs(np.diff(duty if self.prev_duty is None else np.vstack([self.prev_duty, duty]), axis=0))
        self.tv += np.nansum(d, axis=0)
        self.prev_duty = duty[-1:].copy()
        flags = np.nan_to_num(c[:, COL["flags"]], nan=0.0).astype(np.int64)
        self.sat += int(np.count_nonzero(flags & F_SATURATED))
        end = c.shape[0] if self.k_fault is None else max(0, min(c.shape[0], self.k_fault - self.row))
        self.row += c.shape[0]
        w = c[:end]
        if not w.shape[0]:
            return
        self.window_rows += w.shape[0]
        tw = w[:, COL["t_s"]]
        half = tw >= self.t_mid if self.t_mid is not None else np.zeros(tw.size, bool)
        ex, ey, ep = w[:, COL["ex_m"]], w[:, COL["ey_m"]], wrap_angle(w[:, COL["epsi_rad"]])
        self.nonfinite += int(w.shape[0] - np.count_nonzero(np.isfinite(ex) & np.isfinite(ey) & np.isfinite(ep)))
        self.err["dr"].add(tw, half, ex, ey, ep)
        tx, ty, tp = (w[:, COL[k]] for k in ("true_x_m", "true_y_m", "true_psi_rad"))
        if np.isfinite(tx).any() or np.isfinite(ty).any() or np.isfinite(tp).any():
            self.truth_seen = True
            self.err["truth"].add(tw, half, tx - w[:, COL["xr_m"]], ty - w[:, COL["yr_m"]],
                                  wrap_angle(tp - w[:, COL["psir_rad"]]))
            drift = np.hypot(w[:, COL["x_m"]] - tx, w[:, COL["y_m"]] - ty)
            fin = np.flatnonzero(np.isfinite(drift))
            if fin.size:
                self.drift = float(drift[fin[-1]])
            we = (w[:, _W_COLS] - w[:, _TRUE_W_COLS]).ravel()
            we = we[np.isfinite(we)]
            self.w_sq += float(np.sum(np.square(we)))
            self.w_n += we.size

    def result(self, rows: int) -> dict[str, Any]:
        out: dict[str, Any] = {"t_first_s": self.first_t, "t_last_s": self.last_t}
        out.update(self.err["dr"].block())
        out["errors_window"] = {"rows": self.window_rows, "of_rows": rows, "before_fault": self.k_fault is not None,
                                "t_from_s": self.t0, "t_to_s": self.t1,
                                "note": ("peak and steady-state errors over the rows before the first FAULT only"
                                         if self.k_fault is not None else "peak and steady-state errors over every "
                                         "row") + "; streamed from the telemetry files"}
        span = (self.last_t - self.first_t) if self.first_t is not None and self.last_t is not None else 0.0
        out["control_tv_per_s"] = float(np.mean(self.tv)) / span if rows >= 2 and span > 0 else None
        out["saturated_fraction"] = self.sat / rows if rows else None
        out["nonfinite_error_rows"] = self.nonfinite
        if self.truth_seen:
            tb = self.err["truth"].block()
            tb["dead_reckoning_drift_m"] = self.drift
            tb["wheel_speed_rms_error_rad_s"] = math.sqrt(self.w_sq / self.w_n) if self.w_n else None
            out["truth"] = tb
        else:
            out["truth"] = None
        return out


class _ErrAcc:
    """Peak and last-half sums of one error triple, chunk by chunk."""

    def __init__(self) -> None:
        self.peak: dict[str, tuple[float | None, float | None, float]] = {
            a: (None, None, -1.0) for a in _AXES}  # value, time, |value|
        self.sq = {a: 0.0 for a in _AXES}
        self.sm = {a: 0.0 for a in _AXES}
        self.n = {a: 0 for a in _AXES}
        self.pos_sq = 0.0
        self.pos_n = 0

    def add(self, t: np.ndarray, half: np.ndarray, ex: np.ndarray, ey: np.ndarray, ep: np.ndarray) -> None:
        for a, e in zip(_AXES, (ex, ey, ep)):
            ok = np.isfinite(e)
            if ok.any():
                i = np.flatnonzero(ok)[int(np.argmax(np.abs(e[ok])))]
                if abs(e[i]) > self.peak[a][2]:  # strict: the first occurrence wins, as in compute_metrics
                    self.peak[a] = (float(e[i]), _opt(t[i]), abs(float(e[i])))
            h = e[half]
            h = h[np.isfinite(h)]
            self.sq[a] += float(np.sum(np.square(h)))
            self.sm[a] += float(np.sum(h))
            self.n[a] += h.size
        p = np.hypot(ex[half], ey[half])
        p = p[np.isfinite(p)]
        self.pos_sq += float(np.sum(np.square(p)))
        self.pos_n += p.size

    def block(self) -> dict[str, Any]:
        return {
            "peak": {a: self.peak[a][0] for a in _AXES},
            "peak_time_s": {a: self.peak[a][1] for a in _AXES},
            "steady_state_rms": {a: math.sqrt(self.sq[a] / self.n[a]) if self.n[a] else None for a in _AXES},
            "steady_state_mean": {a: self.sm[a] / self.n[a] if self.n[a] else None for a in _AXES},
            "steady_state_position_rms_m": math.sqrt(self.pos_sq / self.pos_n) if self.pos_n else None,
        }


#: The keys of an error block that :func:`error_summary` repeats at the top of the metrics.
SUMMARY_KEYS = ("steady_state_position_rms_m", "steady_state_rms", "steady_state_mean", "peak")


def error_summary(m: Mapping[str, Any]) -> dict[str, Any]:
    """The headline errors, the true pose first: ``{"true_pose": {...} or None, "dead_reckoned": {...}}`` (with
    ``localization = "ekf"`` in the meta, ``"ekf_estimate"`` instead of ``"dead_reckoned"``: :func:`law_pose_key`).

    Each holds ``steady_state_position_rms_m`` [m] and ``steady_state_rms``, ``steady_state_mean`` and ``peak``
    per axis [m, m, rad], copied from the ``truth`` block (the plant's pose against the reference; None where the
    HAL cannot see the plant) and from the top-level blocks (the firmware's dead-reckoned pose, what the paper
    measured). The dead-reckoned errors can understate the true ones many times over on a world with slip.
    """
    tr = m.get("truth")
    return {
        "true_pose": {k: tr.get(k) for k in SUMMARY_KEYS} if isinstance(tr, Mapping) else None,
        law_pose_key(m): {k: m.get(k) for k in SUMMARY_KEYS},
    }


def law_pose_key(m: Mapping[str, Any]) -> str:
    """The name of the errors block of the pose the law saw: ``"dead_reckoned"``, or ``"ekf_estimate"`` where the
    run's meta says ``localization = "ekf"`` (the law's errors are then against the fused pose, not eq. 48's)."""
    return "ekf_estimate" if m.get("localization") == "ekf" else "dead_reckoned"


# --- windows declared by the claims: the start-up peak, the steady state with its drift separated -----------
# A claim about a control law names the part of the run it is about (``claims.WINDOWS``): the start-up
# transient for a peak, a steady window for a steady-state error. The figures below are taken in such a window,
# given in seconds from the run's first row, so that they do not move with the run's length; and the steady
# state's linear drift (dead reckoning's, not the law's) is fitted and reported beside the error it would
# otherwise inflate.


def window_mask(t_s: np.ndarray, t_from_s: float, t_to_s: float) -> np.ndarray:
    """Rows with ``t_from_s <= t - t_first <= t_to_s`` (times from the run's first row) [s]."""
    if t_s.size == 0:
        return np.zeros(0, dtype=bool)
    rel = t_s - float(t_s[0])
    return (rel >= t_from_s) & (rel <= t_to_s)


def window_peak(t_s: np.ndarray, e: np.ndarray, t_from_s: float, t_to_s: float) -> tuple[float | None, float | None]:
    """(signed value, time from the run's start [s]) of the largest |e| inside the window; (None, None) when the
    window holds no finite sample. The first occurrence wins ties."""
    m = window_mask(t_s, t_from_s, t_to_s)
    v, t = _signed_peak(t_s[m], e[m])
    return v, (None if t is None else t - float(t_s[0]))


def drift_fit(t_s: np.ndarray, e: np.ndarray) -> dict[str, float | None]:
    """The error of a steady window split into a line and what is left about it.

    Parameters
    ----------
    t_s : numpy.ndarray
        Times of the window's rows [s].
    e : numpy.ndarray
        The error on one axis [m or rad].

    Returns
    -------
    dict
        ``rate_per_s``: the least-squares slope [unit/s] (the drift); ``level_at_start``: the line's value at
        the window's first row; ``rms``: the plain RMS; ``rms_about_line``: the RMS of the residual about the
        line (what is left once the ramp and its level are removed); ``rms_detrended``: the RMS of
        ``e - rate * (t - t_start)``, the error with the ramp's growth inside the window removed but the level
        at the window's start kept (a constant lag stays, a drift does not count); ``mean``. Values are None with
        fewer than 2 finite samples (``rms`` and ``mean`` need one).
    """
    ok = np.isfinite(e) & np.isfinite(t_s)
    t, x = t_s[ok], e[ok]
    out: dict[str, float | None] = {"rate_per_s": None, "level_at_start": None, "rms": _rms(x), "mean": _mean(x),
                                    "rms_about_line": None, "rms_detrended": None}
    if x.size < 2 or float(t[-1] - t[0]) <= 0.0:
        return out
    tc = t - float(t[0])
    # Centred least squares: slope = cov(t, e) / var(t); well conditioned whatever the window's absolute time.
    tm = float(np.mean(tc))
    slope = float(np.dot(tc - tm, x - np.mean(x)) / np.dot(tc - tm, tc - tm))
    level = float(np.mean(x)) - slope * tm
    out["rate_per_s"] = slope
    out["level_at_start"] = level
    out["rms_about_line"] = float(np.sqrt(np.mean(np.square(x - level - slope * tc))))
    out["rms_detrended"] = float(np.sqrt(np.mean(np.square(x - slope * tc))))
    return out


def _pose_windows(t_s: np.ndarray, errors: tuple[np.ndarray, np.ndarray, np.ndarray],
                  startup_s: tuple[float, float], steady_s: tuple[float, float]) -> dict[str, Any]:
    steady = window_mask(t_s, *steady_s)
    peak: dict[str, float | None] = {}
    peak_t: dict[str, float | None] = {}
    for axis, e in zip(_AXES, errors):
        peak[axis], peak_t[axis] = window_peak(t_s, e, *startup_s)
    return {"startup_peak": peak, "startup_peak_time_s": peak_t,
            "steady": {axis: drift_fit(t_s[steady], e[steady]) for axis, e in zip(_AXES, errors)},
            "steady_rows": int(np.count_nonzero(steady))}


def windowed_metrics(tel: np.ndarray, startup_s: tuple[float, float],
                     steady_s: tuple[float, float]) -> dict[str, Any]:
    """The figures the paired claims judge, in declared windows, true pose first and dead-reckoned beside it.

    Parameters
    ----------
    tel : numpy.ndarray
        Telemetry ``(rows, N_COLS)``; rows from the first FAULT on are left out (as :func:`compute_metrics`).
    startup_s : (float, float)
        The start-up window [s from the run's first row]: where a peak is taken.
    steady_s : (float, float)
        The steady window [s from the run's first row]: where the steady state and its drift are fitted.

    Returns
    -------
    dict
        ``startup_s``, ``steady_s`` (as given); ``poses``: ``{"true": block or None, "dead_reckoned": block}``,
        each block with ``startup_peak`` and ``startup_peak_time_s`` per axis and ``steady`` per axis
        (:func:`drift_fit`); ``steady_control_tv_per_s`` (the control total variation over the steady window,
        mean over wheels [1/s]); ``steady_saturated_fraction`` and ``startup_saturated_fraction`` (share of
        rows with the saturated flag in each window); ``faulted``.
    """
    tel = np.asarray(tel, dtype=float)
    if tel.ndim != 2 or tel.shape[1] != N_COLS:
        raise ValueError(f"telemetry has shape {tel.shape}: expected (rows, N_COLS = {N_COLS})")
    k_fault = first_fault_row(tel[:, COL["state"]])
    if k_fault is not None:
        tel = tel[:k_fault]
    t_s = tel[:, COL["t_s"]]
    dr = (tel[:, COL["ex_m"]], tel[:, COL["ey_m"]], wrap_angle(tel[:, COL["epsi_rad"]]))
    poses: dict[str, Any] = {"true": None, "dead_reckoned": _pose_windows(t_s, dr, startup_s, steady_s)}
    tx, ty, tp = (tel[:, COL[c]] for c in ("true_x_m", "true_y_m", "true_psi_rad"))
    if np.isfinite(tx).any():
        true = (tx - tel[:, COL["xr_m"]], ty - tel[:, COL["yr_m"]], wrap_angle(tp - tel[:, COL["psir_rad"]]))
        poses = {"true": _pose_windows(t_s, true, startup_s, steady_s), "dead_reckoned": poses["dead_reckoned"]}
    steady = window_mask(t_s, *steady_s)
    startup = window_mask(t_s, *startup_s)
    flags = np.nan_to_num(tel[:, COL["flags"]], nan=0.0).astype(np.int64) & F_SATURATED
    return {
        "startup_s": [float(startup_s[0]), float(startup_s[1])],
        "steady_s": [float(steady_s[0]), float(steady_s[1])],
        "poses": poses,
        "steady_control_tv_per_s": _control_tv_per_s(tel[steady]) if steady.any() else None,
        "steady_saturated_fraction": float(np.mean(flags[steady] != 0)) if steady.any() else None,
        "startup_saturated_fraction": float(np.mean(flags[startup] != 0)) if startup.any() else None,
        "faulted": k_fault is not None,
    }
