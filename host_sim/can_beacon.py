"""The simulated beacon node on the CAN bus: the world's beacon fixes as ``BCN_Fix`` frames
(``hal/can/protocol/beacon.py``), sent at their arrival times.

:class:`CanBeaconNode` takes the fixes of the world's :class:`~mwomr.host_sim.beacons.BeaconSensor` (its noise,
dropouts, outliers, faults and its 150 ms + jitter latency: the system's real rate and latency) when they have
arrived, and sends each as one frame whose ``Age`` is the time since its measurement. It rides on the world as its
``beacon_link`` (as the serial link does, ``host_sim/serial_beacon.py``): the world pumps it after every period, so
in lockstep a fix is on the bus in the period it arrives, before that period's feedback.

It sends through the driver nodes' own send path (their fault-injection hook, their frame counts), so the
``mwomr sim-node`` process and the nodes the HIL spawns carry it: :class:`~mwomr.host_sim.driver_node.DriverNodes`
attaches it when ``can.beacon_frame`` is on and the world has beacons.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

from ..hal.can.protocol.beacon import BEACON_DLC, BEACON_ID, beacon_tx, fix_fits, pack_fix

if TYPE_CHECKING:
    from .beacons import BeaconSensor


class CanBeaconNode:
    """The beacon system's node on the bus.

    Parameters
    ----------
    sensor : BeaconSensor
        The world's beacon sensor.
    send : callable
        Sends one ``can.Message`` (the driver nodes' ``_send``).

    Attributes
    ----------
    sent, too_old : int
        Frames sent; fixes not sent because the frame cannot carry them (older than 254 ms, or off the map's
        +-32.767 m).
    """

    def __init__(self, sensor: "BeaconSensor", send: Callable[[Any], None]) -> None:
        import can

        self.sensor = sensor
        self._send = send
        self.tx = beacon_tx()
        self.msg = can.Message(arbitration_id=BEACON_ID, is_extended_id=False, is_rx=False, dlc=BEACON_DLC,
                               data=bytearray(BEACON_DLC))
        self.sent = 0
        self.too_old = 0

    def pump(self, t_s: float) -> None:
        """Send every fix that has arrived by ``t_s`` [s, the world's clock], oldest first."""
        pop = self.sensor.pop_arrived
        f = pop(t_s)
        while f is not None:
            age = t_s - f.t_meas_s
            if fix_fits(f.x_m, f.y_m, age):
                pack_fix(self.msg.data, f.x_m, f.y_m, f.psi_rad, age, self.tx)
                self._send(self.msg)
                self.sent += 1
            else:
                self.too_old += 1
            f = pop(t_s)

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent, "too_old": self.too_old}





def frame_quantised_loopback(cfg: Any, clock: Any, **kwargs: Any) -> Any:
    """The loopback HAL whose world's fixes pass through the ``BCN_Fix`` codec first: x and y rounded to the
    frame's 1 mm, the heading to its 0.1 deg, and the measurement time to the loop's clock minus the age rounded to
    its 1 ms, as the CAN HAL receives them (``hal/can/fixes.py``). In lockstep the CAN HAL's ekf run equals this
    run bit for bit (``tests/tools/test_hil.py``, ``tools/guest/hil_check.py --localization ekf``); against the
    plain loopback run it differs by what the frame's resolution costs. A ``hal_factory`` for
    ``tools/runs/runner.py:run_case``; ``kwargs`` go to the loopback HAL (``world=``)."""
    from ..hal import make_hal
    from ..hal.loopback import LoopbackHal
    from .world import World
    from ..hal.can.protocol.beacon import BeaconRx, unpack_fix

    hal = make_hal("loopback", cfg, clock, **kwargs)
    assert isinstance(hal, LoopbackHal)  # make_hal's "loopback"
    src = hal._world_fix
    if src is None:
        return hal
    world = hal.world
    assert isinstance(world, World)  # the loopback HAL's world here is always host_sim's (make_world)
    period_s = float(world.plant.period_s)
    tx, rx, buf = beacon_tx(), BeaconRx(), bytearray(BEACON_DLC)

    def read_fix(out: Any) -> bool:
        if not src(out):
            return False
        now_s = world.steps * period_s  # the world's clock, which is the loop's in lockstep
        pack_fix(buf, out.x_m, out.y_m, out.psi_rad, now_s - out.t_meas_s, tx)
        unpack_fix(buf, rx)
        out.x_m, out.y_m, out.psi_rad = rx.x_m, rx.y_m, rx.psi_rad
        out.t_meas_s = now_s - rx.age_s
        return True

    hal._world_fix = read_fix
    return hal

__all__ = ["CanBeaconNode", "frame_quantised_loopback"]
