"""The ``can`` backend: the loop's I/O over a CAN bus to the two motor-driver nodes, on python-can.

* :mod:`.protocol`: the bus protocol (the DBC file, E2E protection, the hot-path frame codec), shared with the
  simulated driver nodes;
* :mod:`.bus`: which bus, and how to open it (:class:`BusSpec`);
* :mod:`.hook`: the fault-injection seam between the bus and the codec (:class:`FrameHook`);
* :mod:`.recorder`: the preallocated frame log (:class:`FrameRecorder`);
* :mod:`.backend`: :class:`CanHal`, one class per job stacked (:mod:`.link`, :mod:`.classic_path`,
  :mod:`.secured_path`, :mod:`.startup`).

python-can itself is imported only where a bus or a message is made, so importing this package needs nothing
beyond the standard library.
"""

from .backend import CanHal
from .bus import BusSpec, auto_udp_endpoint, socketcan_unavailable_reason
from .hook import FrameHook
from .recorder import FrameRecorder

__all__ = ["BusSpec", "CanHal", "FrameHook", "FrameRecorder", "auto_udp_endpoint", "socketcan_unavailable_reason"]
