"""The plant's random numbers for a batch: Python's Mersenne Twister, vectorised over streams, and the disturbance.

The scalar plant (``host_sim.plant.Plant``) draws everything from ``random.Random(seed)``. Its initial draws (wheel
spread, phases, the noise's start) are made here by a ``random.Random(seed)`` too; its Mersenne Twister state is then
carried on by :class:`MersenneTwister`, MT19937 vectorised over the streams (the same words, the same 53-bit doubles
as ``random.random``), whose doubles become Gaussians by ``random.gauss``'s own formula. Two robots with the same
seed share one stream, as they would share the numbers.
"""

from __future__ import annotations

import random

import numpy as np

from .laws import Transcendentals

from math import tau as TAU  # 2 pi (the one definition: the standard library's)


class MersenneTwister:
    """MT19937 for U streams in lockstep, vectorised over the streams: the generator of ``random.Random``.

    Python's ``random.random()`` is ``genrand_res53``: two tempered 32-bit outputs a, b give
    (a >> 5) * 2**26 + (b >> 6), scaled by 2**-53. All our streams have drawn the same number of outputs when
    they arrive here (the plant's initial draws), so one position serves them all and each twist is a handful of
    array operations. The state is laid out (624, U), word-major, so that every block of the twist and every
    run of outputs is contiguous.
    """

    N, M = 624, 397
    MATRIX_A = np.uint32(0x9908B0DF)
    UPPER = np.uint32(0x80000000)
    LOWER = np.uint32(0x7FFFFFFF)

    def __init__(self, words: np.ndarray, pos: int) -> None:
        """``words``: (U, 624) state words per stream, as ``random.Random.getstate()`` lists them."""
        self.mt = np.ascontiguousarray(np.asarray(words, dtype=np.uint32).reshape(-1, self.N).T)
        self.pos = int(pos)

    def _twist(self) -> None:
        mt, N, M = self.mt, self.N, self.M
        up, lo, A = self.UPPER, self.LOWER, self.MATRIX_A
        one = np.uint32(1)

        def block(i0: int, i1: int, src0: int) -> None:
            # mt[i] = mt[i + M (mod N)] ^ (y >> 1) ^ (A if y odd), y = upper bit of mt[i] | lower bits of mt[i+1].
            # Within each block every operand is final: i + 1 is not yet rewritten, i + M - N already is.
            y = (mt[i0:i1] & up) | (mt[i0 + 1:i1 + 1] & lo)
            mt[i0:i1] = mt[src0:src0 + (i1 - i0)] ^ (y >> one) ^ ((y & one) * A)

        block(0, N - M, M)  # i in [0, 227): mt[i + 397], not yet rewritten
        block(N - M, 2 * (N - M), 0)  # i in [227, 454): mt[i - 227], rewritten above
        block(2 * (N - M), N - 1, N - M)  # i in [454, 623): mt[i - 227], rewritten in the previous block
        y = (mt[N - 1] & up) | (mt[0] & lo)
        mt[N - 1] = mt[M - 1] ^ (y >> one) ^ ((y & one) * A)

    def raw(self, count: int) -> np.ndarray:
        """The next ``count`` tempered 32-bit outputs of every stream, shape (count, U)."""
        y = np.empty((count, self.mt.shape[1]), dtype=np.uint32)
        done = 0
        while done < count:
            if self.pos >= self.N:
                self._twist()
                self.pos = 0
            take = min(count - done, self.N - self.pos)
            # Copied out: the next twist rewrites these words in place.
            y[done:done + take] = self.mt[self.pos:self.pos + take]
            self.pos += take
            done += take
        # Tempering, in place (one scratch array instead of a temporary per operation).
        t = np.empty_like(y)
        np.right_shift(y, np.uint32(11), out=t)
        y ^= t
        np.left_shift(y, np.uint32(7), out=t)
        t &= np.uint32(0x9D2C5680)
        y ^= t
        np.left_shift(y, np.uint32(15), out=t)
        t &= np.uint32(0xEFC60000)
        y ^= t
        np.right_shift(y, np.uint32(18), out=t)
        y ^= t
        return y

    def random(self, count: int) -> np.ndarray:
        """The next ``count`` values of ``random.random()`` of every stream, shape (count, U)."""
        y = self.raw(2 * count).reshape(count, 2, -1)
        a: np.ndarray = (y[:, 0] >> np.uint32(5)).astype(float)
        b = (y[:, 1] >> np.uint32(6)).astype(float)
        a *= 67108864.0
        a += b
        a *= 1.0 / 9007199254740992.0
        return a


class DisturbanceStreams:
    """The plant's random numbers for each distinct seed, and its disturbance, generated in chunks of periods.

    ``Plant.__init__`` draws from ``random.Random(seed)``: 4 + 4 uniforms (J and b spread), 4 phases and 4
    Gaussians (the noise's start); those are drawn here by a real ``random.Random``. ``Plant.step`` then draws
    4 Gaussians per period; those come from :class:`MersenneTwister`, started from the same state.
    """

    def __init__(self, seeds: np.ndarray, spread: float, noise_a: float, noise_k: float, ops: Transcendentals) -> None:
        self.ops = ops
        self.noise_a = noise_a
        self.noise_k = noise_k
        u_J, u_b, phase, noise0, words = [], [], [], [], []
        pos = None
        for seed in seeds.tolist():
            rng = random.Random(seed)
            u = rng.uniform
            u_J.append([u(-spread, spread) for _ in range(4)])
            u_b.append([u(-spread, spread) for _ in range(4)])
            phase.append([u(0.0, TAU) for _ in range(4)])
            noise0.append([rng.gauss(0.0, 1.0) for _ in range(4)])
            _, internal, gauss_next = rng.getstate()
            # Four Gaussians leave no cached second value, and every stream stands at the same position.
            assert gauss_next is None and (pos is None or internal[-1] == pos)
            pos = internal[-1]
            words.append(internal[:-1])
        self.u_J = u_J  # per stream, Python floats (the plant forms its products in Python)
        self.u_b = u_b
        self.phase = np.array(phase).T.copy()  # (4, U)
        self.noise = np.array(noise0).T.copy()  # (4, U)
        assert pos is not None, "DisturbanceStreams: no seeds"
        self.mt = MersenneTwister(np.array(words, dtype=np.uint32), int(pos))

    def chunk(self, k: int) -> np.ndarray:
        """Advance the AR(1) noise by ``k`` periods; returns tanh(0.5 n) for each, shape (k, 4, U)."""
        ops = self.ops
        U = self.noise.shape[1]
        # Per period and stream the four doubles: (x2pi, log) of the pair for wheels 0/1, then for wheels 2/3.
        r = self.mt.random(4 * k).reshape(k, 2, 2, U)
        # random.gauss: x2pi = random() * TWOPI; g2rad = sqrt(-2 log(1 - random())); cos(x2pi) g2rad, then
        # the cached sin(x2pi) g2rad.
        x2pi = r[:, :, 0] * TAU  # (k, 2, U)
        g2rad = np.sqrt(-2.0 * ops.log(1.0 - r[:, :, 1]))
        g = np.empty((k, 2, 2, U))  # (period, pair, cos/sin, stream) = (period, wheel, stream)
        np.multiply(ops.cos(x2pi), g2rad, out=g[:, :, 0])
        np.multiply(ops.sin(x2pi), g2rad, out=g[:, :, 1])
        # gauss() returns mu + z * sigma = 0.0 + z * 1.0: z * 1.0 is z, and 0.0 + z turns a -0.0 into 0.0. The
        # plant then multiplies by noise_k.
        g += 0.0
        g *= self.noise_k
        kg = g.reshape(k, 4, U)
        hist = np.empty((k, 4, U))
        n = self.noise
        a = self.noise_a
        for i in range(k):
            np.multiply(a, n, out=hist[i])
            hist[i] += kg[i]
            n = hist[i]
        self.noise = n.copy()
        hist *= 0.5
        return ops.tanh(hist)


#: The name the tests and older callers use.
_MersenneTwister = MersenneTwister


class Disturbance:
    """The plant's disturbance [V] (eq. 9 in volts) by plant period, for every robot: ``Plant._disturbance`` at
    each period's midpoint, d = d_smooth sin(omega_d t + phase) + d_noise tanh(0.5 n).

    Generated in chunks of ``chunk_steps`` periods, from period 0 on. Robots are usually at the same period; a robot
    whose RT cycle stalled runs ahead (its plant went on without the firmware), so :meth:`row` can also take a
    period per robot. Memory stays bounded: only the periods from the slowest robot's on are kept.

    Parameters
    ----------
    streams : DisturbanceStreams
        One stream per distinct seed.
    stream_of : ndarray or None
        The stream of each robot; None when robot i has stream i.
    d_smooth, d_noise : ndarray (n,)
        Each robot's smooth and random share of its bound [N*m].
    d_omega : float
        The smooth part's angular frequency [rad/s].
    t_mid : ndarray
        The midpoint time of each plant period [s], accumulated as ``Plant.t`` is.
    chunk_steps : int
        Periods generated at a time.
    """

    def __init__(self, streams: DisturbanceStreams, stream_of: np.ndarray | None, d_smooth: np.ndarray,
                 d_noise: np.ndarray, d_omega: float, t_mid: np.ndarray, chunk_steps: int) -> None:
        self.streams = streams
        self.sidx = stream_of
        self.d_smooth = d_smooth[None, None, :]
        self.d_noise = d_noise[None, None, :]
        self.phase = streams.phase[None, :, :]
        self.d_omega = d_omega
        self.t_mid = t_mid
        self.chunk_steps = int(chunk_steps)
        self.j0 = 0  # the plant period of rows[0]
        self.rows: np.ndarray = np.empty((0, 4, len(d_smooth)))

    def _chunk(self, j: int) -> np.ndarray:
        """The chunk of periods starting at ``j``."""
        kk = min(self.chunk_steps, len(self.t_mid) - j)
        if kk <= 0:
            raise IndexError(f"plant period {j} is beyond the {len(self.t_mid)} periods of this run")
        th_n = self.streams.chunk(kk)
        sin_d = self.streams.ops.sin(self.d_omega * self.t_mid[j:j + kk, None, None] + self.phase)
        if self.sidx is not None:
            th_n = th_n[:, :, self.sidx]
            sin_d = sin_d[:, :, self.sidx]
        d: np.ndarray = self.d_smooth * sin_d + self.d_noise * th_n
        return d

    def _cover(self, j_min: int, j_max: int) -> None:
        """Keep periods ``j_min`` .. ``j_max`` (inclusive) in ``rows``."""
        end = self.j0 + len(self.rows)
        if j_max < end:
            return
        if j_min >= end:
            # The common case: every robot has moved past the chunk; start the next one where this one ended.
            parts = []
            self.j0 = end
        else:
            parts = [self.rows[j_min - self.j0:]]
            self.j0 = j_min
        while end <= j_max:
            c = self._chunk(end)
            parts.append(c)
            end += len(c)
        self.rows = parts[0] if len(parts) == 1 else np.concatenate(parts)

    def row(self, j: int, ahead: np.ndarray | None = None, ahead_idx: np.ndarray | None = None) -> np.ndarray:
        """The disturbance (4, n) of plant period ``j``; robots ``ahead_idx`` are at period ``j + ahead`` instead."""
        if ahead_idx is None or len(ahead_idx) == 0:
            self._cover(j, j)
            here: np.ndarray = self.rows[j - self.j0]
            return here
        assert ahead is not None  # given with ahead_idx
        jj = j + ahead
        self._cover(j, int(jj.max()))
        d: np.ndarray = self.rows[j - self.j0].copy()
        d[:, ahead_idx] = self.rows[jj - self.j0, :, ahead_idx].T
        return d
