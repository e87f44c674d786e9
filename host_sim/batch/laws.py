"""Array versions of the control laws for the batch simulator: NTSM, CSM and ntsm-smooth over N robots at once.

These are host-side ports of ``firmware/laws`` (the firmware keeps its scalar, allocation-free laws; nothing here
runs on the target). Each function evaluates, for every robot of a group at once, exactly the floating-point
operations of its scalar counterpart in the same order, so that an element of the result is the number the
scalar law returns for that robot:

* products of constants are formed in Python first, as the scalar code's left-to-right evaluation does
  (``r4 * g.inv_ab * x`` is ``(r4 * inv_ab) * x``);
* the branches ``if x > L: x = L elif x < -L: x = -L`` become :func:`numpy.clip`, which lets NaN through as they
  do; ``if s > 0: a -= B elif s < 0: a += B`` becomes ``a - B * ((s > 0) - (s < 0))``: for sign 0 that is
  ``a - 0.0 == a`` and a NaN s leaves a unchanged, as the scalar branches do;
* ``math.remainder`` (IEEE remainder, used for the heading error) is ported with the algorithm CPython uses, on
  :func:`numpy.fmod`, which is exact (:func:`ieee_remainder`).

What cannot be made equal by ordering is the transcendental functions: NumPy dispatches sin, cos, exp, log,
tanh and pow to SIMD kernels on some CPUs (AVX-512 here), which may differ from the C library by an ulp or two.
:class:`Transcendentals` therefore has two modes: ``exact=False`` (NumPy's kernels, the fast default) and
``exact=True`` (every transcendental through Python's ``math``/``**``, element by element: the same libm calls
as the scalar code, on any machine, at a fraction of the speed). The package docstring
(``host_sim/batch/__init__.py``) says what that means for matching the scalar closed loop.

Gains are not recomputed here: :func:`group_gains` builds the firmware's own gain objects
(:mod:`mwomr.firmware.laws`) for each distinct per-robot parameter set and stacks their attributes, so a
formula lives only in the firmware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import repeat
from math import tau as TAU  # 2 pi, the one definition (the standard library's)
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence, Union, overload

import numpy as np

from ...firmware.config import Config
from ...firmware.laws import LAWS
from ...firmware.laws.common import E_MAX, EDOT_MAX, W_MAX

PI = math.pi

# numpy.clip is a Python wrapper around the clip ufunc that costs twice the ufunc itself on (4, 1000) arrays;
# the ufunc (same semantics: NaN passes through) where this NumPy exposes it.
clip = getattr(getattr(getattr(np, "_core", None), "umath", None), "clip", None) or np.clip

Scalar = Union[float, np.ndarray]  # a Python float shared by the group, or one value per robot (n,)


def _map1(fn: Callable[[float], float], x: np.ndarray) -> np.ndarray:
    """``fn`` applied element by element through Python (the scalar code's own libm call)."""
    flat = np.fromiter(map(fn, np.ravel(x).tolist()), dtype=float, count=np.size(x))
    return flat.reshape(np.shape(x))


class Transcendentals:
    """sin, cos, tanh, log and the real power, either NumPy's kernels or exactly the scalar code's libm calls.

    Parameters
    ----------
    exact : bool
        True: element-wise ``math.sin`` ... and Python's ``**`` (bit-identical to the scalar firmware and plant on
        any machine, about 10 times slower). False: NumPy's ufuncs.
    """

    def __init__(self, exact: bool = False) -> None:
        self.exact = exact

    def sin(self, x: np.ndarray) -> np.ndarray:
        return _map1(math.sin, x) if self.exact else np.sin(x)

    def cos(self, x: np.ndarray) -> np.ndarray:
        return _map1(math.cos, x) if self.exact else np.cos(x)

    def tanh(self, x: np.ndarray) -> np.ndarray:
        return _map1(math.tanh, x) if self.exact else np.tanh(x)

    def log(self, x: np.ndarray) -> np.ndarray:
        return _map1(math.log, x) if self.exact else np.log(x)

    def pow(self, x: np.ndarray, a: Scalar) -> np.ndarray:
        """x ** a for x >= 0 (the laws take powers of magnitudes only)."""
        if not self.exact:
            powered: np.ndarray = np.power(x, a)
            return powered
        xs = np.ravel(x).tolist()
        exps = np.ravel(np.broadcast_to(a, np.shape(x))).tolist() if isinstance(a, np.ndarray) else repeat(a)
        return np.fromiter(map(pow, xs, exps), dtype=float, count=len(xs)).reshape(np.shape(x))


@overload
def ieee_remainder(x: np.ndarray, y: float) -> np.ndarray: ...


@overload
def ieee_remainder(x: float, y: float) -> float: ...


def ieee_remainder(x: np.ndarray | float, y: float) -> np.ndarray | float:
    """``math.remainder(x, y)`` element-wise, bit for bit, for finite x and y > 0 (NaN for non-finite x).

    CPython's algorithm: m = fmod(|x|, y), c = y - m; r = m if m < c, -c if m > c, and on the tie the even
    multiple, m - 2 fmod((|x| - m)/2, y); the sign of x is applied last. fmod is exact, and so is each step.
    """
    absx = np.abs(x)
    if absx.max(initial=0.0) <= 0.5 * y:
        # |x| <= y/2: the remainder is x itself (on |x| = y/2 the tie keeps x); the common case for headings.
        return x
    m = np.fmod(absx, y)
    c = y - m
    r = np.where(m < c, m, -c)
    tie = m == c
    if np.any(tie):
        r = np.where(tie, m - 2.0 * np.fmod(0.5 * (absx - m), y), r)
    return np.copysign(1.0, x) * r


@dataclass
class LawOut:
    """What a batch law writes, one column per robot: the slots of ``firmware.laws.common`` as arrays."""

    v: np.ndarray  # (4, n) wheel command [N*m]
    s: np.ndarray  # (3, n) sliding variable
    e: np.ndarray  # (3, n) tracking error e = Q - Q_r
    ed: np.ndarray  # (3, n) e_dot
    w: np.ndarray  # (4, n) wheel speeds held to the input domain
    psi_dot: np.ndarray  # (n,)
    A: np.ndarray  # (n,) sqrt(2) sin(psi)
    C: np.ndarray  # (n,) sqrt(2) cos(psi)

    @classmethod
    def empty(cls, n: int) -> "LawOut":
        return cls(np.zeros((4, n)), np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n)), np.zeros((4, n)),
                   np.zeros(n), np.zeros(n), np.zeros(n))

    def view(self, sl: slice) -> "LawOut":
        """The columns ``sl`` (a view: writes go through)."""
        return LawOut(self.v[:, sl], self.s[:, sl], self.e[:, sl], self.ed[:, sl], self.w[:, sl],
                      self.psi_dot[sl], self.A[sl], self.C[sl])


class GroupGains:
    """Gain attributes of one law for a group of robots: a float where all robots share it, else an array (n,).

    Plain instance attributes (the laws read dozens of them per step; a ``__getattr__`` indirection costs).
    """

    def __init__(self, law: str, values: Mapping[str, Scalar]) -> None:
        self.law = law
        self.__dict__.update(values)

    def names(self) -> list[str]:
        return [k for k in self.__dict__ if k != "law"]

    if TYPE_CHECKING:
        # For the checker only: the gains are data, one attribute per slot of the firmware's gain class, set in
        # __init__ (a real __getattr__ would cost every read; the type is what each value is: a float or (n,)).
        def __getattr__(self, name: str) -> Scalar: ...


def group_gains(law: str, cfgs: Sequence[Config]) -> GroupGains:
    """Stack the firmware gain objects of ``law`` built from each robot's configuration.

    Configurations that are equal share one gain object. Every attribute in the gain class's ``__slots__``
    becomes a Python float (equal for all robots) or a float array (one per robot). Derived products the laws
    need are added in Python, in the scalar code's order.
    """
    cls = LAWS[law].gains
    cache: dict[int, Any] = {}
    objs = []
    for c in cfgs:
        key = id(c)
        if key not in cache:
            cache[key] = cls(c)
        objs.append(cache[key])
    slots: list[str] = []
    for k in type(objs[0]).__mro__:
        slots += [s for s in getattr(k, "__slots__", ()) if s not in slots]
    vals: dict[str, Scalar] = {}
    for name in slots:
        col = [getattr(o, name) for o in objs]
        first = col[0]
        if isinstance(first, bool) or all(v == first for v in col):
            vals[name] = first
        else:
            vals[name] = np.array(col, dtype=float)
    # Scalar-code products, formed once: r4 * inv_ab (psi_dot), 0.25 * ab (mixing).
    vals["r4_inv_ab"] = vals["r4"] * vals["inv_ab"]
    vals["q_ab"] = 0.25 * vals["ab"]
    # Per-axis gains stacked as (3, 1) or (3, n), so that the laws run each formula once on all three axes.
    for stacked, names in (("lam_v", ("lam1", "lam2", "lam3")), ("k_v", ("k1", "k2", "k3")),
                           ("B_v", ("B1", "B2", "B3")), ("sig_v", ("sig1", "sig2", "sig3")),
                           ("cphi_v", ("cphi1", "cphi2", "cphi3")), ("lc_v", ("lc1", "lc2", "lc3")),
                           ("N_v", ("N1", "N2", "N3"))):
        if all(nm in vals for nm in names):
            vals[stacked] = np.vstack([np.broadcast_to(np.asarray(vals[nm], dtype=float), (len(cfgs),))
                                       for nm in names])
    return GroupGains(law, vals)


def tracking_errors(pose: np.ndarray, w_in: np.ndarray, ref: Sequence[Scalar], g: GroupGains, out: LawOut,
                    ops: Transcendentals, sin_cos: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Array form of ``common.tracking_errors``. ``sin_cos`` may pass sin(yaw), cos(yaw) already computed."""
    w = clip(w_in, -W_MAX, W_MAX, out=out.w)
    w1, w2, w3, w4 = w[0], w[1], w[2], w[3]
    yaw = pose[2]
    sy, cy = sin_cos if sin_cos is not None else (ops.sin(yaw), ops.cos(yaw))
    A = sy + cy
    C = cy - sy
    r4 = g.r4
    w13 = w1 + w3
    w24 = w2 + w4
    psi_dot = g.r4_inv_ab * (((w1 - w2) - w3) + w4)

    e = out.e
    np.subtract(pose[0], ref[0], out=e[0])
    np.subtract(pose[1], ref[1], out=e[1])
    r2 = ref[2]
    rr = math.remainder(r2, TAU) if isinstance(r2, float) else ieee_remainder(r2, TAU)
    e3 = ieee_remainder(ieee_remainder(yaw, TAU) - rr, TAU)
    if e3.min(initial=PI) <= -PI:  # also true for NaN: np.where keeps it
        e3 = np.where(e3 <= -PI, e3 + TAU, e3)
    e[2] = e3
    ed = out.ed
    np.subtract(r4 * (C * w24 - A * w13), ref[3], out=ed[0])
    np.subtract(r4 * (C * w13 + A * w24), ref[4], out=ed[1])
    np.subtract(psi_dot, ref[5], out=ed[2])
    clip(e[0:2], -E_MAX, E_MAX, out=e[0:2])
    clip(ed, -EDOT_MAX, EDOT_MAX, out=ed)
    out.psi_dot[...] = psi_dot
    out.A[...] = A
    out.C[...] = C


def mix_and_compensate(a1: np.ndarray, a2: np.ndarray, a3: np.ndarray, g: GroupGains, out: LawOut) -> None:
    """Array form of ``common.mix_and_compensate``: v = -k H theta_dot + b0 theta_dot + h^-1 [a1, a2, a3]."""
    w = out.w
    w1, w2, w3, w4 = w[0], w[1], w[2], w[3]
    A = 0.25 * out.A
    C = 0.25 * out.C
    b0 = g.b0
    p3 = g.q_ab * a3
    p13 = -A * a1 + C * a2
    p24 = C * a1 + A * a2
    k = g.half_J0 * out.psi_dot if g.corrected else g.half_J0 * 1.0
    h24 = k * (w2 + w4)
    h13 = k * (w1 + w3)
    v = out.v
    np.add((p13 + p3) - h24, b0 * w1, out=v[0])
    np.add((p24 - p3) + h13, b0 * w2, out=v[1])
    np.add((p13 - p3) - h24, b0 * w3, out=v[2])
    np.add((p24 + p3) + h13, b0 * w4, out=v[3])


def _sign(s: np.ndarray) -> np.ndarray:
    """sign(s) with sign(0) = sign(NaN) = 0, as the scalar laws' branches."""
    return (s > 0.0).astype(float) - (s < 0.0)


def _ref3(ref: Sequence[Scalar], i0: int) -> np.ndarray | float:
    """ref[i0:i0+3] as a (3, 1) column (or (3, n) where the reference differs per robot)."""
    a, b, c = ref[i0], ref[i0 + 1], ref[i0 + 2]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray) or isinstance(c, np.ndarray):
        return np.vstack(np.broadcast_arrays(a, b, c))
    return np.array(((a,), (b,), (c,)))


# Each law in two parts around the shared pieces, so that a batch of several laws runs tracking_errors and
# mix_and_compensate once for all its robots: ``axis_terms`` writes s and returns a = [a1, a2, a3] (the
# argument of h^-1), ``finish`` (optional) adjusts v after the mixing.


def ntsm_axis_terms(out: LawOut, ref: Sequence[Scalar], g: GroupGains, ops: Transcendentals) -> np.ndarray:
    """NTSM: s = e + lambda sig(e_dot)^(p/q); a = 4J0/r (Q_r_ddot - q/(p lambda) sig(e_dot)^(2-p/q)) - B sign(s)."""
    e, ed = out.e, out.ed
    ad = np.abs(ed)
    np.add(e, g.lam_v * np.copysign(ops.pow(ad, g.pq), ed), out=out.s)
    a: np.ndarray = g.c4J0_r * (_ref3(ref, 6) - g.k_v * np.copysign(ops.pow(ad, g.two_minus_pq), ed))
    a -= g.B_v * _sign(out.s)
    return a


def csm_axis_terms(out: LawOut, ref: Sequence[Scalar], g: GroupGains, ops: Transcendentals) -> np.ndarray:
    """CSM: s_c = -(e_dot + lambda_c e); a = 4J0/r (Q_r_ddot - lambda_c e_dot) + N sign(s_c)."""
    e, ed, s = out.e, out.ed, out.s
    lc = g.lc_v
    np.negative(ed + lc * e, out=s)
    a = g.c4J0_r * (_ref3(ref, 6) - lc * ed)
    # Branches, not a + N sign(s): on s = 0 the scalar law leaves a -0.0 alone, and -0.0 + 0.0 is +0.0.
    N = g.N_v
    return np.where(s > 0.0, a + N, np.where(s < 0.0, a - N, a))


def ntsm_smooth_axis_terms(out: LawOut, ref: Sequence[Scalar], g: GroupGains, ops: Transcendentals) -> np.ndarray:
    """ntsm-smooth: NTSM's s and equivalent control, B sat(s / phi) with phi = cphi max(|e_dot|, sigma)^(p/q-1)."""
    e, ed = out.e, out.ed
    ad = np.abs(ed)
    np.add(e, g.lam_v * np.copysign(ops.pow(ad, g.pq), ed), out=out.s)
    a: np.ndarray = g.c4J0_r * (_ref3(ref, 6) - g.k_v * np.copysign(ops.pow(ad, g.two_minus_pq), ed))
    # The scalar law's `a if a > sig else sig` (a NaN e_dot takes the floor).
    sig = g.sig_v
    y = out.s / (g.cphi_v * ops.pow(np.where(ad > sig, ad, sig), g.pq_minus_1))
    clip(y, -1.0, 1.0, out=y)
    a -= g.B_v * y
    return a


def ntsm_smooth_finish(out: LawOut, g: GroupGains) -> None:
    """Null-space damping along n = [1, 1, -1, -1], after the mixing (as the scalar law)."""
    ww = out.w
    wn = g.kn4 * (((ww[0] + ww[1]) - ww[2]) - ww[3])
    v = out.v
    v[0] -= wn
    v[1] -= wn
    v[2] += wn
    v[3] += wn


@dataclass(frozen=True)
class BatchLaw:
    """A law's batch parts; :meth:`__call__` is the whole law for one group."""

    axis_terms: Callable[[LawOut, Sequence[Scalar], GroupGains, Transcendentals], np.ndarray]
    finish: Callable[[LawOut, GroupGains], None] | None = None

    def __call__(self, pose: np.ndarray, w: np.ndarray, ref: Sequence[Scalar], g: GroupGains, out: LawOut,
                 ops: Transcendentals, sin_cos: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        tracking_errors(pose, w, ref, g, out, ops, sin_cos)
        a = self.axis_terms(out, ref, g, ops)
        mix_and_compensate(a[0], a[1], a[2], g, out)
        if self.finish is not None:
            self.finish(out, g)


ntsm_batch = BatchLaw(ntsm_axis_terms)
csm_batch = BatchLaw(csm_axis_terms)
ntsm_smooth_batch = BatchLaw(ntsm_smooth_axis_terms, ntsm_smooth_finish)

#: Batch law by controller name, the same names as ``firmware.laws.LAWS``.
BATCH_LAWS: Mapping[str, BatchLaw] = {
    "ntsm": ntsm_batch,
    "csm": csm_batch,
    "ntsm-smooth": ntsm_smooth_batch,
}

#: Gain attributes every law shares (LawGains: kinematics, nominal wheel model, the compensation form): the
#: batch runs tracking_errors and mix_and_compensate once for all robots with these.
SHARED_GAINS = ("r4", "ab", "inv_ab", "c4J0_r", "b0", "half_J0", "corrected", "r4_inv_ab", "q_ab")
