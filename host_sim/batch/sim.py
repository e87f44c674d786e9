"""The batch simulator itself: :class:`BatchSim` assembles plant, firmware and metrics for N robots of one scenario
and runs them in closed loop, one cycle of every robot per step."""

from __future__ import annotations

import math
from math import tau as TAU  # 2 pi, the one definition (the standard library's)
import time
from typing import Any, Callable, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.fpga.registers import pwm_settings
from ...firmware.references import CircleReference, make_reference
from ...firmware.rt.telemetry import N_COLS
from .firmware import BatchFirmware
from .laws import BATCH_LAWS, SHARED_GAINS, Scalar, Transcendentals, group_gains
from .metrics import BatchResult, Metrics, record_row
from .params import BatchFaults, RobotParams
from .plant import PlantConstants, PlantState, plant_step, plant_times, pwm_seen
from .streams import Disturbance, DisturbanceStreams


class BatchSim:
    """N robots of one scenario in closed loop.

    Parameters
    ----------
    cfg : Config
        A full host configuration (firmware + ``plant``), as ``load_full_config`` gives.
    scenario : str
        ``"lateral"`` or ``"circle"``.
    robots : RobotParams
        One entry per robot.
    exact : bool
        Transcendentals through Python's math (bit-identical to the scalar loop, slow), or NumPy's (default).
    record : sequence of int
        Robots whose full telemetry (the scalar ``COLUMNS`` layout) is kept, for tests and plots.
    chunk_steps : int
        Periods of random numbers generated at a time.
    faults : BatchFaults, optional
        A stuck encoder or a stall per robot, as ``host_sim.faults.FaultyLoopbackHal`` injects them.
    """

    def __init__(self, cfg: Config, scenario: str, robots: RobotParams, exact: bool = False,
                 record: Sequence[int] = (), chunk_steps: int = 32, faults: BatchFaults | None = None) -> None:
        n = len(robots)
        if n == 0:
            raise ValueError("a batch needs at least one robot")
        self.cfg = cfg
        self.scenario = scenario
        self.robots = robots
        self.ops = Transcendentals(exact)
        self.reference = make_reference(scenario, cfg)
        self.duration_s = float(self.reference.duration_s)
        self.chunk_steps = int(chunk_steps)
        self.T = float(cfg.loop.period_s)
        self.n = n

        # Internal order: robots grouped by law, so each law works on a contiguous slice (views, no copies).
        names = [str(x) for x in robots.law]
        self.order = np.array(sorted(range(n), key=lambda i: (list(BATCH_LAWS).index(names[i]), i)), dtype=np.int64)
        self.inv_order = np.empty(n, dtype=np.int64)
        self.inv_order[self.order] = np.arange(n)
        self._R = R = robots.take(self.order)
        self.groups = self._law_groups(cfg, R)

        if faults is not None and len(faults) != n:
            raise ValueError(f"BatchFaults has {len(faults)} robots, the batch {n}")
        self.faults = faults.take(self.order) if faults is not None and faults.any else None
        if self.faults is not None and np.any(self.faults.stall_after_cycle() >= 0) \
                and str(cfg.estimator.method) == "window":
            raise ValueError("a stall with estimator.method = 'window': the batch cannot restart the window "
                             "estimator of one robot alone; use 'observer' or 'diff'")

        od = cfg.odometry
        if (float(od.sideways_scale), float(od.forward_scale), float(od.rotation_scale)) != (1.0, 1.0, 1.0):
            raise ValueError("odometry.*_scale other than 1.0: the batch simulator integrates the nominal kinematics "
                             "only (the ideal plant it models has no roller offset to calibrate); use the scalar "
                             "loop (mwomr run)")

        # --- plant (host_sim.plant.Plant) and its random streams -----------------------------------------------
        pl = cfg.plant
        uniq, self.stream_of = np.unique(R.seed, return_inverse=True)
        self.identity_streams = len(uniq) == n and bool(np.all(self.stream_of == np.arange(n)))
        noise_a = math.exp(-TAU * float(pl.disturbance_noise_hz) * self.T)
        noise_k = math.sqrt(1.0 - noise_a * noise_a)
        self.streams = DisturbanceStreams(uniq, float(pl.wheel_spread), noise_a, noise_k, self.ops)
        self.plant = PlantConstants(cfg, R, self.streams, self.stream_of)
        d_bound = R.disturbance_fraction * cfg.robot.d_bar_V
        self.d_smooth = d_bound * float(pl.disturbance_smooth_share)
        self.d_noise = d_bound - self.d_smooth
        self.d_omega = TAU * float(pl.disturbance_smooth_hz)
        self.kcpr = int(cfg.encoder.counts_per_rev) / TAU  # Plant.encoder_counts

        # --- FPGA / HAL ---------------------------------------------------------------------------------------
        _, top = pwm_settings(float(cfg.drive.pwm_frequency_hz))
        self.pwm_period = float(top + 1)

        # --- reference -----------------------------------------------------------------------------------------
        ref = self.reference
        self._planned = isinstance(ref, CircleReference) and ref.approach == "planned"

        self.record_idx = [int(i) for i in record]
        for i in self.record_idx:
            if not 0 <= i < n:
                raise IndexError(f"record index {i} out of range for {n} robots")

    @staticmethod
    def _law_groups(cfg: Config, R: RobotParams) -> list[tuple[str, slice, Any]]:
        """(law, slice, gains) per law, the gains built by the firmware's own classes per distinct lambda, p/q."""
        n = len(R)
        groups: list[tuple[str, slice, Any]] = []
        cfg_cache: dict[tuple[Any, ...], Config] = {}
        laws_sorted = [str(x) for x in R.law]
        j = 0
        while j < n:
            law = laws_sorted[j]
            k = j
            while k < n and laws_sorted[k] == law:
                k += 1
            cfgs = []
            for i in range(j, k):
                key = (float(R.lam[i]) if math.isfinite(R.lam[i]) else None, int(R.p[i]), int(R.q[i]))
                if key not in cfg_cache:
                    o: dict[str, Any] = {}
                    if key[0] is not None:
                        o.update(lambda1=key[0], lambda2=key[0], lambda3=key[0])
                    if key[1] > 0:
                        o.update(p=key[1], q=key[2])
                    cfg_cache[key] = cfg.replace({"ntsm": o}) if o else cfg
                cfgs.append(cfg_cache[key])
            groups.append((law, slice(j, k), group_gains(law, cfgs)))
            j = k
        g0 = groups[0][2]
        for _, _, g in groups[1:]:
            for name in SHARED_GAINS:
                if not np.array_equal(getattr(g, name), getattr(g0, name)):
                    raise ValueError(f"gain {name} differs between laws; the batch shares it")  # pragma: no cover
        return groups

    # -- reference --------------------------------------------------------------------------------------------
    def _reference(self, t: float, buf: list[float]) -> Sequence[Scalar]:
        """[Q_r, Q_r_dot, Q_r_ddot] at t: Python floats shared by all robots, or arrays where they differ."""
        ref = self.reference
        if self._planned and isinstance(ref, CircleReference) and t < ref.t_approach:
            # The planned approach starts from each robot's own start: the firmware's own segment, per robot.
            out: list[Scalar] = [0.0] * 9
            ref.approach_segment(t, self._R.start_pose[:, 0], self._R.start_pose[:, 1], out)
            return out
        ref.evaluate(t, buf)
        return buf

    def _reference_ahead(self, k: int, ahead: np.ndarray) -> Sequence[Scalar]:
        """The reference of each robot at its own loop time (k + ahead) T, where robots that missed periods run
        ahead of the cycle count: one evaluation per distinct time, combined per robot."""
        T = self.T
        n = self.n
        parts = [(int(a), ahead == a, self._reference((k + int(a)) * T, [0.0] * 9)) for a in np.unique(ahead)]
        out: list[Scalar] = []
        for j in range(9):
            vals = [p[2][j] for p in parts]
            if all(not isinstance(v, np.ndarray) for v in vals) and all(v == vals[0] for v in vals):
                out.append(vals[0])
                continue
            col = np.empty(n)
            for (_, sel, _r), v in zip(parts, vals):
                col[sel] = v[sel] if isinstance(v, np.ndarray) else v
            out.append(col)
        return out

    # -- the run ----------------------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, progress: Callable[[int, int], None] | None = None,
            progress_every: int = 500) -> BatchResult:
        """Run every robot for ``duration_s`` (default the scenario's) and return the metrics.

        ``progress(done_steps, total_steps)`` is called every ``progress_every`` steps and at the end.
        """
        T = self.T
        duration = self.duration_s if duration_s is None else float(duration_s)
        steps = int(round(duration / T))
        n = self.n
        ops = self.ops
        plant = self.plant
        R = self._R

        # Faults: the cycle after which each robot stalls and for how long; the stuck wheels.
        stall_after: np.ndarray | None = None
        stall_len = np.zeros(n, dtype=np.int64)  # [periods] read only where stall_after is set
        stick: tuple[np.ndarray, np.ndarray] | None = None  # (the stuck wheel, from which cycle) per robot
        extra = 0
        if self.faults is not None:
            f = self.faults
            stall_after = f.stall_after_cycle()
            stall_len = np.where(stall_after >= 0, f.stall_periods, 0)
            extra = int(stall_len.max(initial=0))
            if np.any(f.stick_wheel >= 0):
                stick = (f.stick_wheel, f.stick_from_cycle())
        # Each robot's loop time runs ahead of its cycle count by the periods it missed (a stall after the last
        # cycle never shows).
        ahead = np.zeros(n, dtype=np.int64)
        final_ahead = None
        if stall_after is not None:
            final_ahead = np.where((stall_after >= 0) & (stall_after < steps - 1), stall_len, 0)

        state = PlantState(R.start_pose, plant.substeps)
        fw = BatchFirmware(self.cfg, R.start_pose, self.groups, ops)
        metrics = Metrics(n, steps, T, final_ahead, None if stall_after is None else stall_after + 1)
        # Plant time, one period added per period; the disturbance at each period's midpoint.
        dist = Disturbance(self.streams, None if self.identity_streams else self.stream_of, self.d_smooth,
                           self.d_noise, self.d_omega, plant_times(steps + extra, T), self.chunk_steps)
        rec_internal = [int(self.inv_order[i]) for i in self.record_idx]
        rec = np.full((steps, len(rec_internal), N_COLS), np.nan) if rec_internal else None
        frozen = np.zeros(n)
        ref_buf = [0.0] * 9
        missed = None
        t0_wall = time.perf_counter()

        for k in range(steps):
            moved = bool(ahead.any())
            tick: int | np.ndarray = k + ahead if moved else k
            # ---- read (Plant.encoder_counts; FaultyLoopbackHal's stuck wheel) --------------------------------
            counts = np.floor(state.theta * self.kcpr)
            if stick is not None:
                self._stick(counts, k, stick[0], stick[1], frozen)
            # ---- ControlLoop.update: estimate, dead-reckon, reference, law, saturate ------------------------
            fw.estimate(counts, tick, missed)
            fw.dead_reckon(missed)
            ref = self._reference_ahead(k, ahead) if moved else self._reference(k * T, ref_buf)
            fw.law(ref, self._planned or moved, tick)
            fw.saturate(tick)
            # ---- telemetry-equivalent metrics (truth = the plant before this period's step) -----------------
            metrics.add(k, tick, fw, ref, state.xy, state.psi, state.omega)
            if rec is not None:
                t = tick * T if moved else k * T
                record_row(rec[k], t, rec_internal, fw, ref, state.xy, state.psi, state.omega, missed)
            # ---- write (LoopbackHal._write) and the plant's period (Plant.step); a stall runs it on ----------
            seen = pwm_seen(fw.duties, self.pwm_period)
            missed = None
            if stall_after is not None and np.any(stall_after == k):
                stalled = np.flatnonzero(stall_after == k)
                self._stall(state, stalled, stall_len[stalled], seen, k, ahead, dist)
                missed = np.zeros(n, dtype=np.int64)
                missed[stalled] = stall_len[stalled]
                ahead[stalled] += stall_len[stalled]
                moved = True
            idx = np.flatnonzero(ahead) if moved else None
            plant_step(plant, state, seen, dist.row(k, ahead[idx] if moved else None, idx), ops)
            if progress is not None and (k + 1) % progress_every == 0:
                progress(k + 1, steps)
        wall = time.perf_counter() - t0_wall
        if progress is not None:
            progress(steps, steps)

        M = metrics.result(fw, self.inv_order)
        tel = {orig: rec[:, j, :] for j, orig in enumerate(self.record_idx)} if rec is not None else {}
        return BatchResult(M, tel, steps, T, wall, self.robots)

    @staticmethod
    def _stick(counts: np.ndarray, k: int, wheel: np.ndarray, from_cycle: np.ndarray, frozen: np.ndarray) -> None:
        """``encoder_stick``: from cycle ``from_cycle[i]`` on, robot i's wheel ``wheel[i]`` reads the count it had on
        that cycle (``FaultyLoopbackHal._read``)."""
        now = np.flatnonzero((wheel >= 0) & (from_cycle == k))
        frozen[now] = counts[wheel[now], now]
        on = np.flatnonzero((wheel >= 0) & (from_cycle <= k))
        counts[wheel[on], on] = frozen[on]

    def _stall(self, state: PlantState, idx: np.ndarray, periods: np.ndarray, seen: np.ndarray, k: int,
               ahead: np.ndarray, dist: Disturbance) -> None:
        """The RT cycle of robots ``idx`` stalls after cycle ``k`` for ``periods`` periods: their plants run on with
        the duty last written held (``FaultyLoopbackHal._wait_tick``), each from its own plant period."""
        sub_m = self.plant.take(idx)
        for j in range(int(periods.max())):
            go = idx[periods > j]
            if len(go) != len(idx):  # robots whose stall is over wait for the rest
                keep = np.isin(idx, go)
                sub_m_j, sub_s = sub_m.take(np.flatnonzero(keep)), state.take(go)
            else:
                sub_m_j, sub_s = sub_m, state.take(go)
            rows = dist.row(k, ahead + j, np.arange(self.n))[:, go]
            plant_step(sub_m_j, sub_s, seen[:, go], rows, self.ops)
            state.put(go, sub_s)
