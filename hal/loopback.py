"""``loopback``: the embedded default. In-process, against a simulated world, through the FPGA register model.

The HAL side reads and writes the same registers the real FPGA has (encoder counters, PWM compare and max,
direction outputs, the loop timer); the world (a plant behind the register model, built by
``mwomr.host_sim.world.make_world``) steps the plant and drives the counters each tick. This module imports
nothing from ``host_sim``: the world is injected, so any plant behind the same interface runs here unchanged.

Absolute position fixes (``Hal.read_position_fix``) arrive directly: the world's beacon sensor
(``host_sim/beacons.py``, built by ``make_world`` from ``[beacons]``) measures the plant's true pose each period, and
this HAL copies the oldest fix that has arrived into its one preallocated record.
"""

from __future__ import annotations

from typing import Callable, MutableSequence, Optional, Protocol, Sequence

from ..firmware.config import Config
from ..firmware.fpga.personality import FpgaPersonality, configure_personality
from ..firmware.localization import PositionFix
from ..firmware.rt.clock import LoopClock
from .base import Hal


class SimWorld(Protocol):
    """What the loopback HAL needs of a world (``mwomr.host_sim.world.World`` is one): the register model it
    reads and writes, and the three calls that move the simulation."""

    fpga: FpgaPersonality

    def sync(self) -> None: ...

    def step(self) -> None: ...

    def read_truth(self, out: MutableSequence[float]) -> None: ...

    @property
    def has_beacons(self) -> bool:
        """True where the world carries an absolute position sensor (``World.has_beacons``, a read-only property)."""

    def read_position_fix(self, out: PositionFix) -> bool: ...


class LoopbackHal(Hal):
    """The loop's I/O against a simulated world.

    Parameters
    ----------
    cfg : Config
        The validated configuration.
    clock : LockstepClock or MonotonicClock
        The loop clock.
    world : SimWorld
        The plant behind its register model, from ``mwomr.host_sim.world.make_world(cfg, seed, start_pose)``.
        The HAL configures its registers and steps it once per tick; it owns it from then on.
    """

    name = "loopback"
    has_truth = True

    def __init__(self, cfg: Config, clock: LoopClock, world: SimWorld) -> None:
        super().__init__(cfg, clock)
        self.world = world
        self.fpga = world.fpga
        w = world.fpga.wheels
        self._wheels = w
        self._cntr = [c.counter for c in w]
        self._cmp = [c.pwm + "CMP" for c in w]
        # The direction bits of several wheels can share one DIO register (MSP C): write each register once.
        self._dio_regs = sorted({c.dio + "OUT" for c in w})
        self._dio_of = [self._dio_regs.index(c.dio + "OUT") for c in w]
        self._dio_bit = [1 << c.dio_bit for c in w]
        self._dio_val = [0] * len(self._dio_regs)
        # Last value written to each DIO register (-1: unknown). A direction bit changes only on a reversal, and
        # rewriting an output latch with its own value does nothing: skipping it saves a register access (on the
        # target, an FPGA bus transaction) on almost every cycle.
        self._dio_last = [-1] * len(self._dio_regs)
        self._pwm_top = 0
        self._period_us = cfg.loop.period_s * 1e6
        # The world's beacon sensor (host_sim/beacons.py behind World.read_position_fix), if it has one: then this
        # HAL declares the capability (a serial device, set or not, is the base class's).
        self._world_fix: Optional[Callable[[PositionFix], bool]] = (
            world.read_position_fix if world.has_beacons else None)
        if self._world_fix is not None:
            self.position_fixes = True

    def _configure(self) -> None:
        f = self.fpga
        self._pwm_top = configure_personality(f, self._wheels, self.cfg.drive.pwm_frequency_hz)
        f.write("IRQTIMERWRITE", int(round(self._period_us)))
        f.write("IRQTIMERSETTIME", 1)
        self.world.sync()
        last = self._dio_last
        for j in range(len(last)):
            last[j] = -1

    def _close(self) -> None:
        pass

    def _read(self, counts: MutableSequence[int]) -> bool:
        rd = self.fpga.read
        c = self._cntr
        counts[0] = rd(c[0]); counts[1] = rd(c[1]); counts[2] = rd(c[2]); counts[3] = rd(c[3])  # noqa: E702
        return True

    def _write(self, duties: Sequence[float]) -> None:
        wr = self.fpga.write
        period = self._pwm_top + 1
        dv, of, bit, cmp = self._dio_val, self._dio_of, self._dio_bit, self._cmp
        for j in range(len(dv)):
            dv[j] = 0
        # Unrolled over the four wheels: this runs every cycle and the loop's own overhead is a fifth of it.
        d0, d1, d2, d3 = duties[0], duties[1], duties[2], duties[3]
        if d0 < 0.0:
            dv[of[0]] |= bit[0]
            d0 = -d0
        if d1 < 0.0:
            dv[of[1]] |= bit[1]
            d1 = -d1
        if d2 < 0.0:
            dv[of[2]] |= bit[2]
            d2 = -d2
        if d3 < 0.0:
            dv[of[3]] |= bit[3]
            d3 = -d3
        wr(cmp[0], int(d0 * period + 0.5))
        wr(cmp[1], int(d1 * period + 0.5))
        wr(cmp[2], int(d2 * period + 0.5))
        wr(cmp[3], int(d3 * period + 0.5))
        regs, last = self._dio_regs, self._dio_last
        for j in range(len(dv)):
            v = dv[j]
            if v != last[j]:
                wr(regs[j], v)
                last[j] = v

    def _wait_tick(self) -> float:
        f = self.fpga
        self.world.step()
        f.timer_elapse(self._period_us)
        if f.irq_pending:
            # What the RT loop does on the target after the IRQ: acknowledge, then re-arm the one-shot timer.
            f.acknowledge_irq()
            f.write("IRQTIMERSETTIME", 1)
        return self.clock.wait_next()

    def read_truth(self, out: MutableSequence[float]) -> bool:
        self.world.read_truth(out)
        return True

    def _read_fix(self, out: PositionFix) -> bool:
        src = self._world_fix
        return src is not None and src(out)
