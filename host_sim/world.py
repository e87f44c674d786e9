"""The simulated world: a plant (the robot's true dynamics) seen through the myRIO FPGA register model.

Every host backend that puts a plant behind the register model (the loopback HAL, the simulated CAN driver nodes,
the fake ``nifpga`` package) does the same three things each period: read the duties the FPGA's PWM outputs apply,
step the plant with them, and feed the counts the wheels turned through to the quadrature counters. A
:class:`World` does exactly that, and :func:`make_world` builds one from the configuration, choosing the plant
class by ``plant.model`` from :data:`PLANT_MODELS`. The HAL never imports this module: whoever builds a loopback
HAL or the driver nodes builds the world here first and passes it in
(``make_hal("loopback", cfg, clock, world=make_world(cfg, seed, start_pose))``).

The plant's surface (:class:`PlantModel`)
-----------------------------------------
``period_s`` [s], ``pose`` (true [x m, y m, psi rad], updated in place), ``omega`` (true wheel speeds W1..W4
[rad/s], updated in place), ``step(duties)`` (one period with the duties in [-1, 1] at the drive) and
``encoder_counts(out)`` (total quadrature counts since start, unbounded ints). A plant class is built as
``PlantClass(cfg, seed=0, start_pose=(0, 0, 0))`` with the full validated host configuration. A richer plant may
offer ``torque``, ``current_A`` and ``slip`` (lists of four) for metrics; consumers use ``getattr(plant, name,
None)``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Callable, MutableSequence, Optional, Protocol, Sequence

from ..firmware.config import Config, ConfigError
from ..firmware.fpga.personality import FpgaPersonality
from ..firmware.fpga.registers import DEFAULT_WHEELS, WheelChannels

if TYPE_CHECKING:
    from ..firmware.localization import PositionFix
    from .beacons import BeaconSensor

#: The beacon sensor's seed is the world's plus this (so the plant's and the sensor's draws never share a stream).
BEACON_SEED_OFFSET = 10_000

#: ``plant.model`` -> (module under ``mwomr.host_sim``, class name); imported on first use, so that a plant with
#: heavy dependencies costs nothing to whoever does not choose it.
PLANT_MODELS: dict[str, tuple[str, str]] = {
    "ideal": ("plant", "Plant"),
    "mujoco": ("physics.plant", "MujocoPlant"),
}


class BeaconLink(Protocol):
    """Where the world's beacon fixes travel instead of being handed over directly: a serial line
    (``host_sim/serial_beacon.py``) or the beacon node on the CAN bus (``host_sim/can_beacon.py``)."""

    def pump(self, t_s: float) -> None: ...


class PlantModel(Protocol):
    """What a world needs of a plant (see the module docstring)."""

    period_s: float
    pose: list[float]
    omega: list[float]

    def step(self, duties: Sequence[float]) -> None: ...

    def encoder_counts(self, out: MutableSequence[int]) -> None: ...


class World:
    """A plant coupled to a register model: :meth:`step` advances one period. Allocation-free per step.

    Parameters
    ----------
    plant : PlantModel
        The robot's true dynamics.
    fpga : FpgaPersonality
        The register model; its ``wheels`` say which channels physical wheel i is wired to.

    Attributes
    ----------
    duty_of : callable
        ``duty_of(i)`` is the signed duty physical motor i receives; by default what the FPGA's PWM output and
        direction bit give (``fpga.duty_seen``). A board model with more of the hardware (pin routing, a motor
        wired with swapped leads: ``host_sim.fake_nifpga``) replaces it, before the first :meth:`step`.
    count_into : callable
        ``count_into(i, n)`` delivers n quadrature counts of physical wheel i; by default to the FPGA's decoder
        (``fpga.advance_encoder``). Replaced as :attr:`duty_of` is.
    """

    def __init__(self, plant: PlantModel, fpga: FpgaPersonality, beacons: Optional["BeaconSensor"] = None) -> None:
        self.plant = plant
        self.fpga = fpga
        self.beacons = beacons
        #: Where the beacon fixes go instead of :meth:`read_position_fix`: a serial line in the beacon system's
        #: protocol (``host_sim/serial_beacon.py``, set by ``attach_serial_beacon``), the beacon node on the CAN bus
        #: (``host_sim/can_beacon.py``, set by the driver nodes), or None.
        self.beacon_link: Optional[BeaconLink] = None
        self.steps = 0  # periods stepped since the world was built: its clock is steps * plant.period_s
        self.duty_of: Callable[[int], float] = fpga.duty_seen
        self.count_into: Callable[[int, int], None] = fpga.advance_encoder
        self._seen = [0.0] * 4
        self._now = [0, 0, 0, 0]
        self._prev = [0, 0, 0, 0]
        self.sync()

    def sync(self) -> None:
        """Take the plant's current encoder totals as the counters' reference (after a counter reset)."""
        self.plant.encoder_counts(self._prev)

    def step(self) -> None:
        """One period: the duties the motors receive drive the plant; the counts it turned reach the FPGA."""
        duty_of, seen = self.duty_of, self._seen
        for i in range(4):
            seen[i] = duty_of(i)
        plant = self.plant
        plant.step(seen)
        now, prev, count_into = self._now, self._prev, self.count_into
        plant.encoder_counts(now)
        for i in range(4):
            count_into(i, now[i] - prev[i])
            prev[i] = now[i]
        self.steps += 1
        b = self.beacons
        if b is not None:
            # The sensor measures the true pose at the end of the period, on the world's clock, which is the loop's
            # (its cycle k runs after k periods; missed periods step the world too).
            b.sample(self.steps * plant.period_s, plant.pose)
            link = self.beacon_link
            if link is not None:
                link.pump(self.steps * plant.period_s)

    @property
    def has_beacons(self) -> bool:
        """True where the world carries an absolute position sensor (``beacons.enabled``)."""
        return self.beacons is not None

    def read_position_fix(self, out: "PositionFix") -> bool:
        """The oldest beacon fix that has arrived by now into ``out`` (a ``firmware.localization.PositionFix``);
        False when none has, or the world has no beacon sensor, or its fixes travel a serial line (``beacon_link``)."""
        b = self.beacons
        if b is None or self.beacon_link is not None:
            return False
        f = b.pop_arrived(self.steps * self.plant.period_s)
        if f is None:
            return False
        out.t_meas_s = f.t_meas_s
        out.x_m = f.x_m
        out.y_m = f.y_m
        out.psi_rad = f.psi_rad
        return True

    def read_truth(self, out: MutableSequence[float]) -> None:
        """The plant's true state into ``out[0:7]``: [x m, y m, psi rad, w1..w4 rad/s]."""
        p, w = self.plant.pose, self.plant.omega
        out[0], out[1], out[2] = p[0], p[1], p[2]
        out[3], out[4], out[5], out[6] = w[0], w[1], w[2], w[3]


def plant_class(model: str) -> type:
    """The plant class registered as ``model`` in :data:`PLANT_MODELS` (imported on first use).

    Raises
    ------
    ConfigError
        For a model nobody registered, naming ``plant.model`` and the known ones.
    """
    try:
        module, cls = PLANT_MODELS[model]
    except KeyError:
        raise ConfigError("plant.model", model, "known models: " + ", ".join(sorted(PLANT_MODELS))) from None
    plant_cls: type = getattr(importlib.import_module(f"{__package__}.{module}"), cls)
    return plant_cls


def check_world_config(cfg: Config) -> None:
    """The world's own rules that span sections, checked before any work: on the MuJoCo plant, every ``plant.*``
    parameter it does not use must stay at its default (host_sim/plant_params.py), and the robot's tolerances
    must keep every drawn figure physical (host_sim/variation.py).

    Raises
    ------
    ConfigError
        One line naming the parameter, its value and the rule.
    """
    from .plant_params import check_plant_params

    check_plant_params(cfg)
    if str(cfg.plant.model) == "mujoco" and hasattr(cfg, "variation"):
        from .variation import check_variation

        check_variation(cfg)


def make_world(
    cfg: Config,
    seed: int = 0,
    start_pose: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    wheels: tuple[WheelChannels, ...] = DEFAULT_WHEELS,
) -> World:
    """The world of ``cfg``: the plant chosen by ``plant.model``, behind a fresh register model.

    Parameters
    ----------
    cfg : Config
        The full validated host configuration (firmware, ``host_sim`` and HAL schemas).
    seed : int
        The plant's seed: the same seed gives the same plant, bit for bit.
    start_pose : sequence of 3 float
        The robot's true start pose [x m, y m, psi rad] (the scenario's).
    wheels : tuple of WheelChannels, keyword-only
        The FPGA channels each physical wheel is wired to (default: the default personality's mapping). Only a
        board model that rewires the robot (``host_sim.fake_nifpga.FakeWiring``) passes another one.

    Returns
    -------
    World
        Unconfigured registers (all zero): the HAL or node that drives it sets the personality up. With
        ``beacons.enabled`` (the world's own switch; the run wiring, ``tools/runs/config.py:wire_beacons``, sets it
        where the firmware fuses fixes), the world carries the absolute position sensor of ``host_sim/beacons.py``,
        seeded ``BEACON_SEED_OFFSET + seed`` and fault-injected as ``beacons.fault`` says; the loopback HAL hands its
        fixes to the loop (``Hal.read_position_fix``). Without it the world has none (``World.beacons`` is None).
    """
    check_world_config(cfg)
    plant = plant_class(str(cfg.plant.model))(cfg, seed=seed, start_pose=start_pose)
    beacons = None
    # Only where asked: the sensor needs numpy, which the target path's closed loop (tools/target/closed_loop.py,
    # standard library only) does not have.
    if hasattr(cfg, "beacons") and bool(cfg.beacons.enabled):
        from .beacons import BeaconSensor

        beacons = BeaconSensor(cfg, seed=BEACON_SEED_OFFSET + seed)
    return World(plant, FpgaPersonality(wheels), beacons)
