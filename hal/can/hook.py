"""The fault-injection seam of the CAN link: a :class:`FrameHook` sits between the bus and the codec on both
sides (the ``can`` backend and the simulated driver nodes, ``host_sim/driver_node.py``). Every frame received
passes ``hook.rx`` before it is decoded, every frame sent passes ``hook.tx`` before it reaches the bus, and the
hook may release frames later (``rx_pending``, ``tx_pending``). The default is no hook at all, a plain call path;
the injectors themselves live in ``host_sim/fault_injection.py``. :class:`HookedEnd` is what both ends do
around the hook, once.
"""

from __future__ import annotations

import abc
import time
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from .recorder import FrameRecorder


class FrameHook:
    """Pass-through hook between the bus and the codec; fault injectors (``host_sim``) subclass it.

    ``rx`` sees every frame received from the bus before the codec does and returns the frame to decode (the same
    object, a changed copy, or None to drop it). ``tx`` sees every frame the codec produced before it is put on the
    bus and returns what to send (or None). ``rx_pending`` / ``tx_pending`` are polled at every receive and send
    point until they return None, for frames the hook releases later (delayed, duplicated, reordered, replayed or
    spoofed frames).

    The frame objects are their owners': the sender reuses its ``Message`` objects and buffers for the next cycle.
    A hook that keeps or changes a frame must keep or change a copy (``copy.copy(msg)`` with
    ``msg.data = bytearray(msg.data)``).
    """

    def rx(self, msg: Any, now_s: float) -> Any | None:
        return msg

    def tx(self, msg: Any, now_s: float) -> Any | None:
        return msg

    def rx_pending(self, now_s: float) -> Any | None:
        return None

    def tx_pending(self, now_s: float) -> Any | None:
        return None

    def send(self, msg: Any, now_s: float, put: Callable[[Any], None]) -> None:
        """Put ``msg`` through :meth:`tx`, then every frame :meth:`tx_pending` releases, with ``put``."""
        out = self.tx(msg, now_s)
        if out is not None:
            put(out)
        while True:
            extra = self.tx_pending(now_s)
            if extra is None:
                break
            put(extra)


class HookedEnd(abc.ABC):
    """What both ends of the link do around the hook: the ``can`` backend (``hal/can/classic_path.py``) and the
    simulated driver nodes (``host_sim/driver_logic.py``, ``driver_node.py``).

    Every frame sent goes through the hook when there is one, then to ``_put`` (each end puts a frame on its bus
    its own way); every frame received is counted, recorded when there is a recorder, passed through the hook and
    given to ``_decode``; the bus layer's exceptions are counted by type. The hook sees ``_hook_now()``: the
    monotonic clock unless an end has a clock of its own. Nothing here allocates.
    """

    hook: FrameHook | None
    recorder: FrameRecorder | None
    frames_received: int
    bus_errors: dict[str, int]  # exceptions from the bus layer, by type: counted, never fatal

    @abc.abstractmethod
    def _put(self, msg: Any) -> None:
        """Put one frame on the bus, counting a failure (never raising)."""

    @abc.abstractmethod
    def _decode(self, msg: Any) -> None:
        """Decode one frame received (after the hook)."""

    def _hook_now(self) -> float:
        """[s] The time the hook is given."""
        return time.monotonic()

    def _send(self, msg: Any) -> None:
        hook = self.hook
        if hook is not None:
            hook.send(msg, self._hook_now(), self._put)
        else:
            self._put(msg)

    def _handle(self, msg: Any) -> None:
        """One frame from the bus."""
        self.frames_received += 1
        rec = self.recorder
        if rec is not None:
            rec.record(msg, True)
        hook = self.hook
        if hook is not None:
            msg = hook.rx(msg, self._hook_now())
            if msg is None:
                return
        self._decode(msg)

    def _hook_pending(self, hook: FrameHook) -> None:
        """Decode every frame the hook releases now (delayed, duplicated, replayed ...)."""
        now = self._hook_now()
        while True:
            m = hook.rx_pending(now)
            if m is None:
                break
            self._decode(m)

    def _bus_error(self, exc: BaseException) -> None:
        name = type(exc).__name__
        self.bus_errors[name] = self.bus_errors.get(name, 0) + 1
