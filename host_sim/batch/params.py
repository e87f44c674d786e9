"""Per-robot parameters of a batch (:class:`RobotParams`) and the faults it can inject (:class:`BatchFaults`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Sequence

import numpy as np

from ...firmware.config import Config
from ...firmware.references import CircleReference, make_reference
from .laws import BATCH_LAWS


@dataclass
class RobotParams:
    """Per-robot parameters of a batch; every field is an array of length N.

    ``lam``, ``p`` and ``q`` set the NTSM surface (all three axes share lambda, as in the paper's Section 3.2) for
    the ``ntsm`` and ``ntsm-smooth`` laws; NaN / 0 mean "the configuration's". The start pose is both the
    plant's true start and the dead reckoning's initial pose (eq. 48 needs an accurate start), as
    ``ControlLoop`` takes ``reference.start_pose`` for both.
    """

    law: np.ndarray  # str per robot: "ntsm", "csm", "ntsm-smooth"
    seed: np.ndarray  # int
    inertia_scale: np.ndarray
    friction_scale: np.ndarray
    drive_gain_scale: np.ndarray
    disturbance_fraction: np.ndarray
    start_pose: np.ndarray  # (N, 3) [m, m, rad]
    lam: np.ndarray  # NaN: the configuration's ntsm.lambda1..3
    p: np.ndarray  # 0: the configuration's ntsm.p
    q: np.ndarray  # 0: the configuration's ntsm.q

    def __post_init__(self) -> None:
        n = len(self.law)
        self.law = np.asarray(self.law, dtype=object)
        self.seed = np.asarray(self.seed, dtype=np.int64)
        for name in ("inertia_scale", "friction_scale", "drive_gain_scale", "disturbance_fraction", "lam"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float))
        self.p = np.asarray(self.p, dtype=np.int64)
        self.q = np.asarray(self.q, dtype=np.int64)
        self.start_pose = np.asarray(self.start_pose, dtype=float).reshape(n, 3)
        for name in ("seed", "inertia_scale", "friction_scale", "drive_gain_scale", "disturbance_fraction",
                     "lam", "p", "q"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"RobotParams.{name} has {len(getattr(self, name))} entries, law has {n}")
        bad = sorted({str(x) for x in self.law} - set(BATCH_LAWS))
        if bad:
            raise KeyError(f"unknown controller {', '.join(bad)}; known: {', '.join(BATCH_LAWS)}")

    def __len__(self) -> int:
        return len(self.law)

    @classmethod
    def nominal(cls, cfg: Config, scenario: str, laws: Sequence[str] | str, seeds: Sequence[int] | None = None
                ) -> "RobotParams":
        """Robots as ``mwomr run`` would simulate them: the configuration's plant and start, one per law/seed.

        ``laws`` is one name per robot (or one name for all, with ``seeds`` giving the count).
        """
        if isinstance(laws, str):
            n = len(seeds) if seeds is not None else 1
            laws = [laws] * n
        n = len(laws)
        seeds = list(range(n)) if seeds is None else list(seeds)
        pl = cfg.plant
        start = make_reference(scenario, cfg).start_pose

        def full(v: float) -> np.ndarray:
            return np.full(n, float(v))

        return cls(law=np.array(list(laws), dtype=object), seed=np.array(seeds), inertia_scale=full(pl.inertia_scale),
                   friction_scale=full(pl.friction_scale), drive_gain_scale=full(pl.drive_gain_scale),
                   disturbance_fraction=full(pl.disturbance_fraction), start_pose=np.tile(start, (n, 1)),
                   lam=np.full(n, np.nan), p=np.zeros(n, dtype=np.int64), q=np.zeros(n, dtype=np.int64))

    def take(self, idx: Sequence[int] | np.ndarray | slice) -> "RobotParams":
        """The robots ``idx`` as a new RobotParams."""
        return RobotParams(law=self.law[idx], seed=self.seed[idx], inertia_scale=self.inertia_scale[idx],
                           friction_scale=self.friction_scale[idx], drive_gain_scale=self.drive_gain_scale[idx],
                           disturbance_fraction=self.disturbance_fraction[idx], start_pose=self.start_pose[idx],
                           lam=self.lam[idx], p=self.p[idx], q=self.q[idx])

    @staticmethod
    def concat(parts: Sequence["RobotParams"]) -> "RobotParams":
        return RobotParams(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in (
            "law", "seed", "inertia_scale", "friction_scale", "drive_gain_scale", "disturbance_fraction",
            "start_pose", "lam", "p", "q")})

    def overrides(self, i: int, path_start: tuple[float, float] = (0.0, 0.0)) -> dict[str, dict[str, Any]]:
        """The configuration overrides that make the scalar loop simulate robot ``i``.

        The start goes in as ``reference.initial_offset_x_m/_y_m``, which is Case 2's start: ``run_case(
        config(cfg, i), "circle", law, seed=seed[i])`` reproduces robot ``i``. Case 1's reference always starts
        at the origin; a lateral robot started elsewhere needs its reference's ``start_pose`` set by hand (as
        ``tests/host_sim/test_batch.py`` does).
        """
        # The offset is relative to the circle's start point (``path_start``: CircleReference.path_start).
        o: dict[str, dict[str, Any]] = {
            "reference": {"initial_offset_x_m": float(self.start_pose[i, 0]) - path_start[0],
                          "initial_offset_y_m": float(self.start_pose[i, 1]) - path_start[1]},
            "plant": {"inertia_scale": float(self.inertia_scale[i]), "friction_scale": float(self.friction_scale[i]),
                      "drive_gain_scale": float(self.drive_gain_scale[i]),
                      "disturbance_fraction": float(self.disturbance_fraction[i])}}
        ntsm: dict[str, Any] = {}
        if math.isfinite(self.lam[i]):
            ntsm.update(lambda1=float(self.lam[i]), lambda2=float(self.lam[i]), lambda3=float(self.lam[i]))
        if self.p[i] > 0:
            ntsm.update(p=int(self.p[i]), q=int(self.q[i]))
        if ntsm:
            o["ntsm"] = ntsm
        return o

    def config(self, cfg: Config, i: int) -> Config:
        """The scalar configuration of robot ``i`` (see :meth:`overrides`)."""
        return cfg.replace(self.overrides(i, CircleReference.from_config(cfg).path_start))


@dataclass
class BatchFaults:
    """Per-robot faults, as ``host_sim.faults.FaultyLoopbackHal`` injects them with ``rate = 0`` (once each).

    Reads are counted as the HAL counts them: read 1 is the one ``ControlLoop.start`` takes, read ``k + 2`` the
    one of cycle ``k`` (0-based). Every field is an int array of length N; -1 means "no such fault".

    Attributes
    ----------
    stick_wheel, stick_read : ndarray
        ``encoder_stick``: wheel ``stick_wheel`` (0..3) reads the count it had at read ``stick_read``
        (``FaultSpec.start_cycle``) from then on.
    stall_read, stall_periods : ndarray
        ``overrun``: after read ``stall_read`` (``FaultSpec.start_cycle``) the RT cycle stalls for
        ``stall_periods`` periods (``FaultSpec.stall_periods``): the plant runs on with the last duty held and the
        loop sees that many missed periods at its next cycle.
    """

    stick_wheel: np.ndarray
    stick_read: np.ndarray
    stall_read: np.ndarray
    stall_periods: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.stick_wheel)
        for f in fields(self):
            arr = np.asarray(getattr(self, f.name), dtype=np.int64).reshape(-1)
            if len(arr) != n:
                raise ValueError(f"BatchFaults.{f.name} has {len(arr)} entries, stick_wheel has {n}")
            setattr(self, f.name, arr)
        if np.any((self.stick_wheel < -1) | (self.stick_wheel > 3)):
            raise ValueError("BatchFaults.stick_wheel: a wheel index 0..3, or -1 for none")
        if np.any((self.stick_wheel >= 0) & (self.stick_read < 1)):
            raise ValueError("BatchFaults.stick_read: >= 1 (read 1 is the loop's start) where a wheel sticks")
        if np.any((self.stall_read >= 0) & (self.stall_periods < 1)):
            raise ValueError("BatchFaults.stall_periods: >= 1 where a stall is scheduled")

    def __len__(self) -> int:
        return len(self.stick_wheel)

    @classmethod
    def none(cls, n: int) -> "BatchFaults":
        """No fault on any of ``n`` robots."""
        m = np.full(n, -1, dtype=np.int64)
        return cls(m.copy(), m.copy(), m.copy(), np.zeros(n, dtype=np.int64))

    def take(self, idx: Sequence[int] | np.ndarray | slice) -> "BatchFaults":
        return BatchFaults(*(getattr(self, f.name)[idx] for f in fields(self)))

    @staticmethod
    def concat(parts: Sequence["BatchFaults"]) -> "BatchFaults":
        return BatchFaults(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(BatchFaults)))

    def stall_after_cycle(self) -> np.ndarray:
        """The cycle (0-based) after which each robot's RT cycle stalls; -1 for none (a stall scheduled after the
        start read, read 1, never happens: the HAL waits for a tick only after a cycle)."""
        k = self.stall_read - 2
        return np.where((self.stall_read >= 2) & (self.stall_periods > 0), k, -1)

    def stick_from_cycle(self) -> np.ndarray:
        """The cycle (0-based) from which each robot's stuck wheel reads its frozen count (0: from the start read
        on, whose count is 0); -1 for none."""
        return np.where(self.stick_wheel >= 0, np.maximum(self.stick_read - 2, 0), -1)

    @property
    def any(self) -> bool:
        return bool(np.any(self.stick_wheel >= 0) or np.any(self.stall_after_cycle() >= 0))
