"""The simulated driver nodes' world coupling: the FPGA registers they write, configured and driven as
:class:`~mwomr.hal.loopback.LoopbackHal` does (PWM compare and direction bits), and the world's step behind them."""

from __future__ import annotations

from ..firmware.fpga.personality import configure_personality
from ..firmware.fpga.registers import EncCnfg
from .driver_state import ENABLED as _ENABLED
from .driver_state import DriverNode, NodesState


class WorldCoupling(NodesState):
    """Duties into the registers, encoder counters out, one world step per period (see :mod:`.driver_state`)."""

    def _setup_fpga(self) -> None:
        self._pwm_top = configure_personality(self.fpga, self._wheels, float(self.cfg.drive.pwm_frequency_hz))
        self.world.sync()

    def _apply(self, wheel: int, duty: float) -> None:
        """Duty -> PWM compare and direction bit of one wheel (the rounding LoopbackHal._write uses)."""
        c = self._wheels[wheel]
        f = self.fpga
        reg = c.dio + "OUT"
        bit = 1 << c.dio_bit
        v = f.read(reg)
        if duty < 0.0:
            v |= bit
            duty = -duty
        else:
            v &= ~bit
        if duty > 1.0:
            duty = 1.0
        f.write(c.pwm + "CMP", int(duty * (self._pwm_top + 1) + 0.5))
        f.write(reg, v)

    def _apply_node(self, node: DriverNode) -> None:
        a, b = node.wheels
        if node.state == _ENABLED:
            d = self.cmd_duties
            self._apply(a, d[a])
            self._apply(b, d[b])
        else:
            self._apply(a, 0.0)
            self._apply(b, 0.0)

    def _step_plant(self) -> None:
        self.world.step()
        self.periods += 1

    def _restart_counters(self, node: DriverNode) -> None:
        """Node ``node``'s encoder counters restart at zero, as an FPGA reset does."""
        for w in node.wheels:
            c = self._wheels[w]
            self.fpga.write(c.encoder + "CNFG", EncCnfg.RESET)
            self.fpga.write(c.encoder + "CNFG", EncCnfg.ENABLE)
