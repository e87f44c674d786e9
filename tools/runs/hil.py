"""Host-in-the-loop runs over a CAN bus: the driver-node process, the firmware on the bus, the frame log, the stop.

:func:`run_hil` is what ``mwomr hil`` does. The firmware (:class:`~mwomr.firmware.rt.loop.ControlLoop` on the
``can`` HAL, run by :func:`~mwomr.tools.runs.runner.run_case`) runs in the calling process; the two driver nodes and
the plant run in their own process (:class:`NodeProcess`, ``mwomr sim-node``), unless ``node="external"`` says
that nodes are already on the bus (another terminal's ``mwomr sim-node``, or real drivers on ``can0``). On the
``virtual`` interface, which cannot leave the process, the nodes run in-process instead, served from the HAL's
waits (``pump``).

Stopping: whatever ends the run (its end, its first FAULT with ``stop_on_fault``, the default, an exception, or
SIGINT / SIGTERM, which stop the loop between cycles), the loop's own ``finally`` commands zero duty and
``DISABLE``, the HAL closes the bus, the telemetry (streamed to disk as the run went) is flushed, the frame log
is flushed and closed, ``metrics.json`` is written (with ``"interrupted"`` after a signal), and the node process
gets SIGTERM (SIGKILL after a grace period). A signal during the set-up (the node process starting) unwinds it
(:class:`~mwomr.firmware.rt.app.Interrupted`). The node process is also told the firmware's pid
(``--parent-pid``) and stops by itself if its parent dies, so no node outlives its run.
"""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NoReturn

from ...firmware.config import Config
from ...firmware.references import make_reference
from ...firmware.rt.app import Interrupted, StopOnSignals, raise_if_signalled
from ...hal.can.bus import BusSpec
from ..errors import CliError
from .processes import end_child
from .runner import RunResult, note_late_signal, run_case, write_interrupted
from .sim_node import read_events

MODES = ("lockstep", "realtime")
NODE_READY_TIMEOUT_S = 120.0  # [s] generous: under emulation (the QEMU guest, TCG) a node takes 15-30 s to start
#: overrides NODE_READY_TIMEOUT_S [s]: tools/guest/hil_check.py sets it, since TCG at a host load factor of 10 made
#: a secured node's start exceed 120 s (2026-12-22)
NODE_READY_ENV = "MWOMR_NODE_READY_TIMEOUT_S"
NODE_STOP_GRACE_S = 3.0


class HilError(CliError):
    """A host-in-the-loop run that cannot go on (a node process that did not start, say)."""


def _env_seconds(name: str, default_s: float) -> float:
    """A positive number of seconds from the environment variable ``name``, or ``default_s`` when it is unset."""
    text = os.environ.get(name, "")
    try:
        value = float(text) if text else default_s
    except ValueError:
        value = -1.0
    if not 0.0 < value < float("inf"):
        raise HilError(f"{name}={text!r}: must be a number of seconds > 0")
    return value


class NodeProcess:
    """A ``mwomr sim-node`` child process; its stdout and stderr (JSON events, then any traceback) go to ``log_path``.

    Use :meth:`start`, then :meth:`wait_ready`; :meth:`stop` always ends it.
    """

    def __init__(self, proc: subprocess.Popen[bytes], log_path: Path, spec: BusSpec, log_file: Any) -> None:
        self.proc = proc
        self.log_path = log_path
        self.spec = spec
        self._log_file = log_file

    @classmethod
    def start(
        cls,
        spec: BusSpec,
        log_path: Path,
        mode: str = "lockstep",
        scenario: str = "circle",
        seed: int = 0,
        config_path: Path | None = None,
        parent_pid: int | None = None,
        rt_priority: int = 0,
    ) -> "NodeProcess":
        _env_seconds(NODE_READY_ENV, NODE_READY_TIMEOUT_S)  # a bad value is refused before the node starts
        argv = [sys.executable, "-m", "mwomr.tools.cli", "sim-node", *spec.cli_args(), "--mode", mode,
                "--seed", str(seed), "--scenario", scenario,
                "--parent-pid", str(os.getpid() if parent_pid is None else parent_pid)]
        if config_path is not None:
            argv += ["--config", str(config_path)]
        if rt_priority:
            argv += ["--rt-priority", str(rt_priority)]
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_file = open(log_path, "w")
        # Its own session: a Ctrl-C at the terminal reaches the firmware only, which then stops the node in
        # order (zero duty first).
        try:
            proc = subprocess.Popen(argv, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        except BaseException:
            log_file.close()
            raise
        try:
            return cls(proc, log_path, spec, log_file)
        except BaseException:  # a signal between the fork and the handle: no node without its owner
            cls(proc, log_path, spec, log_file).stop()
            raise

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def events(self) -> list[dict[str, Any]]:
        return read_events(self.log_path)

    def wait_ready(self, timeout_s: float | None = None) -> dict[str, Any]:
        """Block until the node has opened the bus (its ``ready`` event); raise HilError if it died or hung.
        ``timeout_s`` None: ``$MWOMR_NODE_READY_TIMEOUT_S``, else :data:`NODE_READY_TIMEOUT_S`."""
        if timeout_s is None:
            timeout_s = _env_seconds(NODE_READY_ENV, NODE_READY_TIMEOUT_S)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for ev in self.events():
                if ev.get("event") == "ready":
                    return ev
            if not self.alive():
                break
            time.sleep(0.02)
        tail = self.log_path.read_text()[-2000:] if self.log_path.exists() else ""
        # Said before stop(): a node still starting at the deadline is then killed, and its status (-15, -9)
        # would read as a node that died by itself.
        state = (f"was not ready within {timeout_s:g} s (stopped)" if self.alive()
                 else f"exited with status {self.proc.returncode} before it was ready")
        self.stop()
        raise HilError(f"the driver-node process {state} on {self.spec.describe()}:\n{tail}")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` (a test's crash of the node)."""
        if self.alive():
            os.kill(self.proc.pid, sig)

    def stop(self, grace_s: float = NODE_STOP_GRACE_S) -> int:
        """SIGTERM, then SIGKILL after ``grace_s``; returns the exit status (negative: the signal that ended it)."""
        try:
            end_child(self.proc, signal.SIGTERM, grace_s)
            return int(self.proc.returncode if self.proc.returncode is not None else self.proc.wait())
        finally:
            self._log_file.close()

    def exit_stats(self) -> dict[str, Any] | None:
        for ev in self.events()[::-1]:  # the last exit event
            if ev.get("event") == "exit":
                return ev
        return None


def write_config_toml(cfg: Config, path: Path) -> Path:
    """Every value of ``cfg`` as a TOML file of overrides, so that a node process loads exactly this configuration
    (including overrides made in memory with ``Config.replace``)."""
    lines = ["# The effective configuration of this run (every parameter), as the node process loaded it."]
    for section, values in cfg.as_dict().items():
        lines.append(f"\n[{section}]")
        for key, v in values.items():
            if isinstance(v, bool):
                text = "true" if v else "false"
            elif isinstance(v, (int, float)):
                text = repr(v)
            else:
                text = json.dumps(str(v))  # a JSON string is a valid TOML basic string
            lines.append(f"{key} = {text}")
    path.write_text("\n".join(lines) + "\n")
    return path


def count_frames(path: Path) -> dict[str, Any]:
    """Frames in a candump-format log (``(t) channel ID#DATA R|T``), in total and by ID and direction."""
    by_id: Counter[str] = Counter()
    total = 0
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            total += 1
            ident = parts[2].split("#", 1)[0]
            direction = parts[3] if len(parts) > 3 else "?"
            by_id[f"{ident} {direction}"] += 1
    return {"frames": total, "by_id": dict(sorted(by_id.items()))}


def write_outputs(res: RunResult, out_dir: Path) -> None:
    """``metrics.json`` (the telemetry went to disk as the run went)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(res.metrics, indent=2) + "\n")


def run_hil(
    cfg: Config,
    scenario: str,
    controller: str,
    mode: str = "lockstep",
    spec: BusSpec | None = None,
    seed: int = 0,
    duration_s: float | None = None,
    out_dir: Path | None = None,
    config_path: Path | None = None,
    node: str = "spawn",
    frame_log: bool = True,
    progress: Callable[[int, int], None] | None = None,
    on_node_started: Callable[[NodeProcess], None] | None = None,
    rt_priority: int = 0,
    hook: Any = None,
    stop_on_fault: bool = True,
    handle_signals: bool = True,
    keep_telemetry: bool = True,
    guard: StopOnSignals | None = None,
    on_running: Callable[[], None] | None = None,
    stall_probe: bool = True,
) -> RunResult:
    """One scenario with one controller, the firmware on the CAN bus and the driver nodes behind it.

    Parameters
    ----------
    cfg : Config
        Full configuration (the ``can`` section included). The node process gets all of it, written to
        ``out_dir/config.toml``, so that both sides agree; ``config_path`` (the user's file) is only recorded.
    mode : {"lockstep", "realtime"}
        Lockstep: simulated time, one plant period per command pair (deterministic). Realtime: the loop and the
        plant both at ``1 / loop.period_s`` on the wall clock.
    spec : BusSpec, optional
        The bus; default from ``cfg`` (``can.channel = auto`` gives this run a multicast group of its own).
    node : {"spawn", "external"}
        Start the driver-node process, or use nodes already on the bus.
    frame_log : bool
        With ``out_dir``, log every frame sent and received to ``out_dir/frames.log`` (candump format).
    on_node_started : callable, optional
        Called with the :class:`NodeProcess` once it is ready (tests use it to kill the node mid-run).
    rt_priority : int
        Real-time mode: run the loop and the node process under SCHED_FIFO at this priority (0: don't). Where it
        is refused, the run goes on under the normal scheduler and ``metrics["hil"]["rt_priority"]`` says 0.
    hook : FrameHook, optional
        The firmware side's fault-injection hook (``mwomr.host_sim.fault_injection.BusFaultHook``), between its
        codec and the bus.
    stop_on_fault : bool
        End the run at the first FAULT (default): a lost node would otherwise cost every remaining cycle its
        feedback wait in lockstep, and the duties are zero from the FAULT on anyway.
    handle_signals : bool
        In the main thread, SIGINT, SIGTERM and SIGHUP stop the run between cycles (during the set-up: unwind it,
        with ``metrics.json`` written and its phase in ``interrupted_phase``).
    guard : StopOnSignals, optional
        One the caller installed already (``mwomr hil``, from its first check on); its phase is advanced here.
    stall_probe : bool
        Real time: run ``cyclictest`` beside the loop at its priority (:mod:`~mwomr.tools.runs.stall_probe`), and
        say in ``metrics["stall_probe"]`` whether a host stall longer than the ride-through coincided with a FAULT.
    on_running : callable, optional
        Called once the nodes answered and the loop is RUNNING (``mwomr hil`` prints the classic protocol's
        warning there, after every error the start-up can give).
    keep_telemetry : bool
        As ``run_case``'s.

    Returns
    -------
    RunResult
        ``metrics`` has ``hal_stats`` (frames, rejects by reason, stale and missing feedback, round trip), ``node``
        (the node process's own figures at exit) and ``frame_log`` (frames counted in the log).
    """
    raise_if_signalled()  # a signal already stopped a run in this process: start no other
    s = _HilSession(cfg=cfg, scenario=scenario, mode=mode, spec=_checked_spec(cfg, mode, node, spec), seed=seed,
                    out_dir=out_dir, node=node, rt_priority=rt_priority, hook=hook, duration_s=duration_s)
    guard, own_guard = _take_guard(guard, handle_signals)
    early: Interrupted | None = None
    probe_result: dict[str, Any] | None = None
    try:
        meta = _set_up(s, guard, on_node_started, frame_log, stall_probe, config_path)
        # Telemetry streams to out_dir as the run goes (a real-time loop drains raw binary rows, converted to CSV
        # once it has stopped: formatting text in the drain would stall a cycle for milliseconds).
        res = run_case(cfg, scenario, controller, hal="can", seed=seed, duration_s=duration_s, out_dir=out_dir,
                       realtime=s.realtime, progress=progress, extra_meta={"hil": meta}, hal_kwargs=s.hal_kwargs,
                       stop_on_fault=stop_on_fault, guard=guard, keep_telemetry=keep_telemetry,
                       on_running=on_running)
    except Interrupted as exc:  # a set-up phase: the node is stopped below, then metrics.json says where it was
        early = exc
    finally:
        probe_result = _tear_down(s)
        if own_guard and early is None and sys.exc_info()[0] is not None:
            guard.__exit__()  # an error unwinds: the guard goes with it (else it stays until metrics.json is written)
    if early is not None:
        _record_interrupted(s, early, guard, own_guard)
    if probe_result is not None:
        _attach_probe(res, probe_result, s)
    try:
        return _finish_hil(res, s.node_proc, s.in_process, out_dir, s.writer, guard)
    finally:
        if own_guard:
            guard.__exit__()


def _checked_spec(cfg: Config, mode: str, node: str, spec: BusSpec | None) -> BusSpec:
    """The run's bus (``spec``, else the configuration's), checked, with ``mode`` and ``node`` checked first."""
    if mode not in MODES:
        raise HilError(f"mode {mode!r}: must be one of {', '.join(MODES)}")
    if node not in ("spawn", "external"):
        raise HilError(f"node {node!r}: must be 'spawn' or 'external'")
    spec = spec if spec is not None else BusSpec.from_config(cfg)
    spec.check()
    return spec


def _set_up(s: _HilSession, guard: StopOnSignals, on_node_started: Callable[[NodeProcess], None] | None,
            frame_log: bool, stall_probe: bool, config_path: Path | None) -> dict[str, Any]:
    """Everything before the loop: the nodes' side of the bus, the frame log, real-time scheduling, the stall
    probe; returns the run's ``metrics["hil"]``."""
    import can

    _open_bus_side(s, guard, on_node_started)
    if frame_log and s.out_dir is not None:
        s.writer = can.Logger(str(s.out_dir / "frames.log"))
        s.hal_kwargs["log_writer"] = s.writer
    _enter_realtime(s)
    meta = {"mode": s.mode, "bus": s.spec.describe(),
            "node": s.node if s.spec.interface != "virtual" else "in-process",
            "rt_priority": s.rt_applied, "config": str(config_path) if config_path is not None else None}
    if s.realtime and stall_probe:
        # the run's planned length bounds the probe's own (an orphan of a SIGKILLed run ends by itself)
        run_s = make_reference(s.scenario, s.cfg).duration_s if s.duration_s is None else s.duration_s
        s.probe = _start_probe(s.cfg, s.out_dir, float(run_s))
    return meta


@dataclass
class _HilSession:
    """What the steps of :func:`run_hil` share: the run's settings and everything it started, to stop again."""

    cfg: Config
    scenario: str
    mode: str
    spec: BusSpec
    seed: int
    out_dir: Path | None
    node: str  # "spawn" or "external"
    rt_priority: int  # real time: SCHED_FIFO for the loop and the node process at this priority (0: don't)
    hook: Any = None  # the firmware side's FrameHook, between its codec and the bus
    hal_kwargs: dict[str, Any] = field(default_factory=dict)  # for the can HAL (make_hal)
    node_proc: NodeProcess | None = None  # the spawned node process
    in_process: tuple[Any, Any, Any] | None = None  # the virtual interface's (fw_bus, node_bus, DriverNodes)
    writer: Any = None  # the frame log (can.Logger)
    probe: Any = None  # the StallProbe beside a real-time loop
    gc_was_enabled: bool = True
    rt_applied: int = 0  # the SCHED_FIFO priority this process got (0: none)
    old_policy: tuple[int, Any] | None = None  # the scheduler policy and param to restore
    duration_s: float | None = None  # [s] the run's length (None: the scenario's)

    def __post_init__(self) -> None:
        self.hal_kwargs.setdefault("mode", self.mode)
        if self.hook is not None:
            self.hal_kwargs["hook"] = self.hook
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        self.gc_was_enabled = gc.isenabled()

    @property
    def realtime(self) -> bool:
        return self.mode == "realtime"


def _take_guard(guard: StopOnSignals | None, handle_signals: bool) -> tuple[StopOnSignals, bool]:
    """The caller's signal guard (its phase set back to this run's set-up), or one of our own, entered where this
    is the main thread and signals are ours to handle: ``(guard, own_guard)``."""
    import threading

    if guard is not None:
        guard.phase = "preflight"  # this run's set-up (the guard may have seen a previous run to its end)
    own_guard = guard is None and handle_signals and threading.current_thread() is threading.main_thread()
    if guard is None:
        guard = StopOnSignals()
    if own_guard:
        guard.__enter__()
    return guard, own_guard


def _open_bus_side(s: _HilSession, guard: StopOnSignals,
                   on_node_started: Callable[[NodeProcess], None] | None) -> None:
    """The nodes' side of the bus: in this process on the virtual interface, else the spawned node process
    (ready) or, with ``node="external"``, nobody started here."""
    if s.spec.interface == "virtual":
        if s.node == "external":
            raise HilError("--interface virtual cannot reach nodes outside this process")
        _start_in_process_nodes(s)
        return
    s.hal_kwargs["spec"] = s.spec
    if s.node == "spawn":
        guard.phase = "node start-up"
        _start_node_process(s)
        if on_node_started is not None and s.node_proc is not None:
            on_node_started(s.node_proc)


def _start_in_process_nodes(s: _HilSession) -> None:
    """The virtual interface cannot leave the process: both buses and the driver nodes here, the nodes served
    from the HAL's waits (``pump``)."""
    import can

    from ...hal.can.secoc.endpoints import fw_receive_ids, node_receive_ids
    from ...host_sim.driver_node import DriverNodes
    from ...host_sim.world import make_world

    cfg = s.cfg
    secoc = bool(cfg.can.secoc)
    fw_ids = fw_receive_ids(secoc, bool(cfg.can.beacon_frame))
    ids_fw = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in fw_ids]
    ids_node = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in node_receive_ids(secoc)]
    channel = f"{s.spec.channel}-{os.getpid()}-{time.monotonic_ns()}"
    fw_bus = can.Bus(interface="virtual", channel=channel, can_filters=ids_fw)
    node_bus = can.Bus(interface="virtual", channel=channel, can_filters=ids_node)
    start_pose = make_reference(s.scenario, cfg).start_pose
    s.in_process = (fw_bus, node_bus, DriverNodes(cfg, node_bus, make_world(cfg, s.seed, start_pose), mode=s.mode))
    s.in_process[2].poll(0.0)  # the first heartbeat
    s.hal_kwargs.update(bus=fw_bus, pump=s.in_process[2].poll)


def _start_node_process(s: _HilSession) -> None:
    """``mwomr sim-node`` as a child process on the run's configuration, waited for until ready."""
    cfg, out_dir = s.cfg, s.out_dir
    tag = f"mwomr-node-{os.getpid()}-{time.monotonic_ns()}"
    scratch = Path(os.environ.get("TMPDIR", "/tmp"))
    log_path = out_dir / "node.log" if out_dir is not None else scratch / f"{tag}.log"
    # The node loads the very configuration the firmware runs with (also what Config.replace changed).
    node_cfg = write_config_toml(cfg, out_dir / "config.toml" if out_dir is not None else scratch / f"{tag}.toml")
    # The node process stands in for driver hardware with CPUs of its own: in real time it runs under SCHED_FIFO
    # too (just below the loop's realtime.priority, unless rt_priority says otherwise), or a loaded host starves
    # it and its late answers read as stale feedback (96.9 % fresh at normal priority on this 2-core VM under
    # load). Where refused, it runs on the normal scheduler.
    node_prio = s.rt_priority if s.rt_priority else max(0, int(cfg.realtime.priority) - 1)
    s.node_proc = NodeProcess.start(s.spec, log_path, mode=s.mode, scenario=s.scenario, seed=s.seed,
                                    config_path=node_cfg, rt_priority=node_prio if s.realtime else 0)
    s.node_proc.wait_ready()


def _enter_realtime(s: _HilSession) -> None:
    """Real time: SCHED_FIFO at ``rt_priority`` where given and allowed, and the cycle collector's heap frozen."""
    s.rt_applied = 0
    if s.realtime and s.rt_priority:
        try:
            old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.rt_priority))
            s.old_policy = old_policy
            s.rt_applied = s.rt_priority
        except (AttributeError, OSError):
            pass
    if s.realtime:
        # The loop allocates nothing that needs the cycle collector; freezing what exists keeps a collection
        # from scanning the whole heap in the middle of a 1 ms cycle.
        gc.collect()
        gc.freeze()


def _start_probe(cfg: Config, out_dir: Path | None, run_s: float) -> Any:
    """``cyclictest`` beside the loop from its start: an independent witness of the host's stalls (its files in
    ``out_dir``, else a scratch folder)."""
    from .stall_probe import StallProbe

    return StallProbe.start(out_dir if out_dir is not None else Path(os.environ.get("TMPDIR", "/tmp"))
                            / f"mwomr-probe-{os.getpid()}-{time.monotonic_ns()}",
                            int(cfg.realtime.priority), spike_us=1000, run_s=run_s)


def _tear_down(s: _HilSession) -> dict[str, Any] | None:
    """Stop what the run started, whatever ended it: the probe (its result returned), the scheduler and the
    collector back, the frame log, the node process, the in-process buses."""
    probe_result = s.probe.stop() if s.probe is not None else None
    if s.rt_applied and s.old_policy is not None:
        try:
            os.sched_setscheduler(0, s.old_policy[0], s.old_policy[1])
        except OSError:
            pass
    if s.realtime:
        gc.unfreeze()
        if s.gc_was_enabled:
            gc.enable()
    if s.writer is not None:
        s.writer.stop()
    if s.node_proc is not None:
        s.node_proc.stop()
    if s.in_process is not None:
        s.in_process[0].shutdown()
        s.in_process[1].shutdown()
    return probe_result


def _record_interrupted(s: _HilSession, early: Interrupted, guard: StopOnSignals, own_guard: bool) -> NoReturn:
    """A signal in a set-up phase: ``metrics.json`` naming the phase (and the node's figures), then raised on."""
    node_info: dict[str, Any] = {}
    if s.node_proc is not None:
        node_info = {"node": s.node_proc.exit_stats(), "node_exit_status": s.node_proc.proc.returncode}
    try:
        write_interrupted(s.out_dir, early, **node_info)
    finally:
        if own_guard:
            guard.__exit__()
    raise early


def _attach_probe(res: RunResult, probe_result: dict[str, Any], s: _HilSession) -> None:
    """The stall probe's summary into the metrics; without ``out_dir`` its scratch files go."""
    res.metrics["stall_probe"] = _attribute(probe_result, res, s.cfg)
    if s.out_dir is None:  # its files went to a scratch folder of its own: the summary is all that stays
        import shutil

        shutil.rmtree(s.probe.out_dir, ignore_errors=True)
        res.metrics["stall_probe"]["files"] = []


def _attribute(probe: dict[str, Any], res: RunResult, cfg: Config) -> dict[str, Any]:
    """The probe's summary, with the FAULT (if any) set against the host stalls it recorded."""
    from .stall_probe import attribute_faults, public

    m = res.metrics
    t0 = m.get("clock_t0_monotonic_s")
    fault_t = m.get("fault_t_s")
    reason = str(m.get("fault_reason"))
    ride = float(cfg.safety.overrun_ride_through_ms if reason == "OVERRUN" else cfg.safety.stale_ride_through_ms)
    when = None if (t0 is None or fault_t is None) else float(t0) + float(fault_t)
    out = public(probe)
    out["fault"] = attribute_faults(probe, when, reason, ride)
    late = m.get("loop_lateness_us") or {}
    out["loop_max_lateness_us"] = late.get("max")
    return out


def _finish_hil(res: RunResult, node_proc: NodeProcess | None, in_process: Any, out_dir: Path | None, writer: Any,
                guard: StopOnSignals) -> RunResult:
    """The node's figures and the frame count into the metrics, and ``metrics.json`` (a signal meanwhile noted)."""
    if node_proc is not None:
        res.metrics["node"] = node_proc.exit_stats()
        res.metrics["node_exit_status"] = node_proc.proc.returncode
        if out_dir is None:
            node_proc.log_path.unlink(missing_ok=True)
            node_proc.log_path.with_suffix(".toml").unlink(missing_ok=True)
    elif in_process is not None:
        res.metrics["node"] = {"event": "exit", "why": "in-process", "stats": in_process[2].stats()}
    res.out_dir = out_dir
    if out_dir is not None:
        if writer is not None:
            res.metrics["frame_log"] = {"path": str(out_dir / "frames.log"), **count_frames(out_dir / "frames.log")}
        note_late_signal(res.metrics, guard)
        write_outputs(res, out_dir)
    res.interrupted = res.metrics.get("interrupted")
    return res
