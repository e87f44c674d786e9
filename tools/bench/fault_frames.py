"""What goes out on the wire when a node is lost: a real-time HIL run over udp_multicast (hop limit 0), the node
process killed mid-run, and the firmware's frames.log read back (docs/reliability.md, "The FAULT cycle's frames").

    python -m mwomr.tools.bench.fault_frames [--kill-after S] [--out DIR]

Prints, from frames.log: the last feedback frame received from the killed node, the first command frame with
Mode=DISABLE, the time between them, and how many command frames with Mode=ENABLE went out after the FAULT
(0 since issue 24: the cycle that faults sends DISABLE).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from ...hal.can.bus import BusSpec
from ...hal.can.log_reader import LoggedFrame, read_frames_log
from ...hal.can.protocol import CMD_IDS, FEEDBACK_IDS, CommandMode


def _mode(data: bytes) -> int:
    """The classic command frame's Mode bits."""
    return (data[1] >> 4) & 0x03


def analyse(frames: Sequence[LoggedFrame], killed_node: int = 0) -> dict[str, Any]:
    """The wire's account of a lost node: last feedback from it, the first DISABLE command after the run's
    ENABLE ones, and the ENABLE commands sent after that first DISABLE (none expected)."""
    cmds = [(f.t_s, f.arbitration_id, f.data) for f in frames if f.arbitration_id in CMD_IDS and f.direction == "T"]
    first_enable = next((k for k, (_t, _i, d) in enumerate(cmds) if _mode(d) == CommandMode.ENABLE), None)
    if first_enable is None:
        return {"error": "no command frame ever said ENABLE"}
    first_disable = next((k for k in range(first_enable, len(cmds)) if _mode(cmds[k][2]) == CommandMode.DISABLE),
                         None)
    if first_disable is None:
        return {"error": "no DISABLE after the ENABLE commands"}
    t_dis = cmds[first_disable][0]
    fb = [f.t_s for f in frames
          if f.arbitration_id == FEEDBACK_IDS[killed_node] and f.direction == "R" and f.t_s <= t_dis]
    t_fb = fb[-1] if fb else None
    enable_after = sum(1 for t, _i, d in cmds[first_disable:] if _mode(d) == CommandMode.ENABLE)
    return {"t_last_feedback_s": t_fb, "t_first_disable_s": t_dis,
            "last_feedback_to_disable_ms": None if t_fb is None else (t_dis - t_fb) * 1e3,
            "disable_pair_ids": [hex(i) for _t, i, _d in cmds[first_disable:first_disable + 2]],
            "enable_commands_after_first_disable": enable_after,
            "commands_after_first_disable": len(cmds) - first_disable}


def main(argv: list[str] | None = None) -> int:
    from ..runs.config import load_full_config
    from ..runs.hil import run_hil

    p = argparse.ArgumentParser(prog="python -m mwomr.tools.bench.fault_frames", description=__doc__.split("\n")[0])
    p.add_argument("--kill-after", type=float, default=3.0, metavar="S", help="kill the node after S s (default 3)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="keep the run's files here")
    args = p.parse_args(argv)
    if not 0.5 <= args.kill_after <= 60.0:
        print(f"fault_frames: error: --kill-after {args.kill_after}: must be in 0.5..60 [s]", file=sys.stderr)
        return 2
    cfg = load_full_config(None)
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="mwomr-fault-frames-"))
    box: dict[str, Any] = {}
    period = float(cfg.loop.period_s)

    def progress(k: int, _n: int) -> None:
        if k * period >= args.kill_after and "killed" not in box:
            box["node"].kill(signal.SIGKILL)
            box["killed"] = k

    res = run_hil(cfg, "circle", "ntsm", mode="realtime", spec=BusSpec.from_config(cfg, interface="udp_multicast"),
                  duration_s=args.kill_after + 5.0, out_dir=out, progress=progress,
                  on_node_started=lambda node: box.__setitem__("node", node))
    report = {"final_state": res.metrics["final_state"], "fault_reason": res.metrics["fault_reason"],
              "fault_t_s": res.metrics["fault_t_s"], "killed_at_cycle": box.get("killed"),
              **analyse(read_frames_log(out / "frames.log")), "out": str(out)}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
