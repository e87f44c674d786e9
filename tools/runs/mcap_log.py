"""Telemetry as MCAP, so that Foxglove and PlotJuggler users open a run directly (``mwomr run --mcap``).

One channel per signal group, JSON-encoded with a JSON Schema each (the encoding both viewers read without a
plugin). Every message carries the loop time ``t_s``; its log and publish times are that time in nanoseconds.
Field names are the telemetry CSV's columns (units in the names, firmware/rt/telemetry.py). ``state`` and ``flags``
are integers, with ``state_name`` and ``flag_names`` beside them (:class:`~mwomr.firmware.safety.State`,
:class:`~mwomr.firmware.rt.loop.Flag`). The truth channels are written only for the rows where the HAL saw the
plant: a hil run, whose truth columns are NaN throughout, has none. The run's metadata (scenario, controller,
seed, ...) goes in an MCAP metadata record named ``mwomr.run``.

The ``mcap`` package (the format's own Python library, in ``mwomr[host]``) is imported only here.

A telemetry CSV written elsewhere (the target's app, an older run) converts with::

    python -m mwomr.tools.runs.mcap_log out/run/ntsm/telemetry.csv      # writes out/run/ntsm/telemetry.mcap
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ...firmware.rt.loop import Flag
from ...firmware.rt.telemetry import COL, N_COLS
from ...firmware.safety import State

#: topic -> the telemetry columns it carries (besides t_s), in the CSV's order.
GROUPS: dict[str, tuple[str, ...]] = {
    "/pose": ("x_m", "y_m", "psi_rad"),
    "/reference": ("xr_m", "yr_m", "psir_rad"),
    "/error": ("ex_m", "ey_m", "epsi_rad"),
    "/sliding": ("s1", "s2", "s3"),
    "/command": ("v1_V", "v2_V", "v3_V", "v4_V"),
    "/duty": ("duty1", "duty2", "duty3", "duty4"),
    "/wheel_speed": ("w1_rad_s", "w2_rad_s", "w3_rad_s", "w4_rad_s"),
    "/status": ("state", "flags"),
    "/truth/pose": ("true_x_m", "true_y_m", "true_psi_rad"),
    "/truth/wheel_speed": ("true_w1_rad_s", "true_w2_rad_s", "true_w3_rad_s", "true_w4_rad_s"),
    "/localization": ("est_x_m", "est_y_m", "est_psi_rad", "loc_pos_std_m", "loc_flags"),
}
_INT_COLUMNS = ("state", "flags")
#: Channels a run has only sometimes: the truth (not in hil) and the EKF's estimate (localization.mode = ekf only).
_TRUTH_TOPICS = ("/truth/pose", "/truth/wheel_speed", "/localization")
_METADATA_NAME = "mwomr.run"


def _schema(topic: str) -> dict[str, Any]:
    props: dict[str, Any] = {"t_s": {"type": "number", "description": "loop time at the start of the cycle [s]"}}
    for name in GROUPS[topic]:
        props[name] = {"type": "integer" if name in _INT_COLUMNS else "number"}
    if topic == "/status":
        props["state_name"] = {"type": "string", "enum": [s.name for s in State]}
        props["flag_names"] = {"type": "array", "items": {"type": "string", "enum": [f.name for f in Flag]}}
    return {"type": "object", "title": f"mwomr{topic.replace('/', '.')}", "properties": props,
            "required": ["t_s", *GROUPS[topic]]}


def _flag_names(bits: int) -> list[str]:
    return [f.name for f in Flag if bits & int(f) and f.name is not None]


def write_mcap(tel: np.ndarray, path: Path, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write telemetry rows to an MCAP file.

    Parameters
    ----------
    tel : numpy.ndarray
        Telemetry, shape (rows, N_COLS), columns as firmware/rt/telemetry.py COLUMNS.
    path : Path
        The file to create (overwritten); its folder must exist.
    metadata : mapping, optional
        The run's description; values are written as text (non-strings as JSON).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        ``tel`` is not 2-D with N_COLS columns, or a time is not finite.
    """
    from mcap.writer import CompressionType, Writer

    tel = np.asarray(tel, dtype=float)
    if tel.ndim != 2 or tel.shape[1] != N_COLS:
        raise ValueError(f"telemetry shape {tel.shape}: expected (rows, {N_COLS})")
    t = tel[:, COL["t_s"]]
    if not np.all(np.isfinite(t)):
        raise ValueError("telemetry: a non-finite t_s; MCAP log times must be finite")
    path = Path(path)
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="mwomr")
        channels: dict[str, int] = {}
        for topic in GROUPS:
            if topic in _TRUTH_TOPICS and not np.isfinite(tel[:, [COL[c] for c in GROUPS[topic]]]).any():
                continue  # no truth (hil) or no estimate (dead reckoning): no channel, rather than one of nulls
            sid = w.register_schema(name=_schema(topic)["title"], encoding="jsonschema",
                                    data=json.dumps(_schema(topic)).encode())
            channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        seq = {topic: 0 for topic in channels}
        cols = {topic: [COL[c] for c in GROUPS[topic]] for topic in channels}
        for row in tel:
            ts = float(row[COL["t_s"]])
            ns = int(round(ts * 1e9))
            for topic, cid in channels.items():
                values = row[cols[topic]]
                if topic in _TRUTH_TOPICS and not np.isfinite(values).all():
                    continue
                msg: dict[str, Any] = {"t_s": ts}
                for name, v in zip(GROUPS[topic], values.tolist()):
                    if name in _INT_COLUMNS:
                        msg[name] = int(v)
                    else:
                        # JSON has no NaN or infinity: such a value (a law's output before FAULT) goes as null.
                        msg[name] = v if math.isfinite(v) else None
                if topic == "/status":
                    msg["state_name"] = State(msg["state"]).name
                    msg["flag_names"] = _flag_names(msg["flags"])
                w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq[topic],
                              data=json.dumps(msg, allow_nan=False).encode())
                seq[topic] += 1
        if metadata:
            w.add_metadata(_METADATA_NAME, {str(k): v if isinstance(v, str) else json.dumps(v, default=str)
                                            for k, v in metadata.items()})
        w.finish()  # type: ignore[no-untyped-call]  # mcap 1.x leaves Writer.finish unannotated
    return path


def read_mcap(path: Path) -> tuple[np.ndarray, dict[str, str]]:
    """Read an MCAP file that :func:`write_mcap` wrote back into telemetry rows.

    Returns
    -------
    (numpy.ndarray, dict)
        The rows, shape (rows, N_COLS), in time order (NaN where a message was absent: truth, or a null), and the
        ``mwomr.run`` metadata (empty when there is none).
    """
    from mcap.reader import make_reader

    rows: dict[int, np.ndarray] = {}
    meta: dict[str, str] = {}
    with Path(path).open("rb") as f:
        reader = make_reader(f)
        for _schema_rec, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic not in GROUPS:
                continue
            msg = json.loads(message.data)
            row = rows.get(message.log_time)
            if row is None:
                row = rows[message.log_time] = np.full(N_COLS, np.nan)
                row[COL["t_s"]] = msg["t_s"]
            for name in GROUPS[channel.topic]:
                v = msg.get(name)
                row[COL[name]] = np.nan if v is None else float(v)
        for rec in reader.iter_metadata():
            if rec.name == _METADATA_NAME:
                meta = dict(rec.metadata)
    tel = np.array([rows[k] for k in sorted(rows)]) if rows else np.empty((0, N_COLS))
    return tel, meta


def main(argv: Sequence[str] | None = None) -> int:
    """Convert telemetry CSV files to MCAP beside them; exit status 2 with one line for a file that is not one."""
    import argparse
    import sys

    from .metrics import read_telemetry_csv

    p = argparse.ArgumentParser(prog="python -m mwomr.tools.runs.mcap_log",
                                description="Write FILE.mcap beside each telemetry CSV FILE.csv (one channel per "
                                "signal group; metrics.json beside it, if any, goes into the metadata).")
    p.add_argument("csv", nargs="+", type=Path, metavar="FILE.csv")
    args = p.parse_args(argv)
    for path in args.csv:
        try:
            tel = read_telemetry_csv(path)
            meta_path = path.with_name("metrics.json")
            meta: dict[str, Any] = {}
            if meta_path.is_file():
                doc = json.loads(meta_path.read_text(encoding="utf-8"))
                meta = {k: doc.get(k) for k in ("scenario", "controller", "hal", "seed", "final_state",
                                                "fault_reason") if k in doc}
            out = write_mcap(tel, path.with_suffix(".mcap"), meta or None)
        except (OSError, ValueError) as exc:
            print(f"mcap_log: error: {path}: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        print(out)
    return 0


__all__ = ["GROUPS", "main", "read_mcap", "write_mcap"]


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
