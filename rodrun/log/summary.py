"""Facts about a log file for ``rodrun info``: ``summarize`` and ``format_summary``.

Part of :mod:`rodrun.log` (the file format is described there).
"""

from __future__ import annotations

import os
from typing import Any, Mapping

from ..errors import LogError
from .reader import _load
from .schema import METADATA_END, METADATA_RUN

def summarize(path: str | os.PathLike, *, allow_truncated: bool = False) -> dict:
    """Facts about a log for ``rodrun info`` (JSON-serializable dict).

    Keys: path, size_bytes, library, truncated, stop_reason, message_count,
    start_time / end_time / duration (simulation time, s), chunk_count,
    compression, channels (topic, schema, schema_encoding, message_encoding,
    message_count), metadata {name: {key: value}}, attachments (name,
    media_type, size_bytes).
    """
    path, raw = _load(path, allow_truncated)
    if not any(rec.name == METADATA_RUN for rec in raw.metadata):  # the same words as read_run
        raise LogError(f"MCAP log {path} has no '{METADATA_RUN}' metadata: not a rodrun log")
    schemas = raw.schemas
    chans = []
    counts = {cid: len(msgs) for cid, msgs in raw.messages.items()}
    stats = raw.summary.statistics if raw.summary is not None else None
    if stats is not None:
        counts = dict(stats.channel_message_counts)
    for cid, ch in sorted(raw.channels.items()):
        sch = schemas.get(ch.schema_id)
        chans.append(
            {
                "topic": ch.topic,
                "schema": sch.name if sch else "",
                "schema_encoding": sch.encoding if sch else "",
                "message_encoding": ch.message_encoding,
                "message_count": int(counts.get(cid, 0)),
            }
        )
    all_ns = [ns for msgs in raw.messages.values() for ns in msgs.log_ns]
    if stats is not None and stats.message_count:
        start_ns, end_ns = stats.message_start_time, stats.message_end_time
    elif all_ns:
        start_ns, end_ns = min(all_ns), max(all_ns)
    else:
        start_ns = end_ns = 0
    chunk_indexes = raw.summary.chunk_indexes if raw.summary is not None else []
    return {
        "path": str(path),
        "size_bytes": path.stat().st_size,
        "library": raw.header_library,
        "truncated": raw.truncated,
        "stop_reason": raw.stop_reason,
        "message_count": int(sum(c["message_count"] for c in chans)),
        "start_time": start_ns * 1e-9,
        "end_time": end_ns * 1e-9,
        "duration": (end_ns - start_ns) * 1e-9,
        "chunk_count": len(chunk_indexes) if raw.summary is not None else None,
        "compression": sorted({ci.compression or "none" for ci in chunk_indexes}),
        "channels": chans,
        "metadata": {rec.name: dict(rec.metadata) for rec in raw.metadata},
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "size_bytes": len(a.data)} for a in raw.attachments
        ],
    }


def _human_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def format_summary(d: Mapping[str, Any]) -> str:
    """Human-readable text of :func:`summarize`'s dict (for ``rodrun info``)."""
    run = d["metadata"].get(METADATA_RUN, {})
    end = d["metadata"].get(METADATA_END)
    lines = [
        f"file:        {d['path']} ({_human_bytes(d['size_bytes'])})",
        f"library:     {d['library']}",
    ]
    if d["truncated"]:
        lines.append(f"TRUNCATED:   no valid summary/footer ({d['stop_reason']}); showing the readable part")
    if run:
        lines += [
            f"run:         {run.get('name', '?')}  seed {run.get('seed', '?')}  rodrun {run.get('rodrun_version', '?')}",
            f"started:     {run.get('start_time', '?')}",
            f"spec sha256: {run.get('spec_sha256', '?')}",
        ]
    if end:
        msg = f"  ({end['message']})" if end.get("message") else ""
        lines.append(
            f"status:      {end.get('status', '?')}  sim {float(end.get('sim_time', 'nan')):.4g} s"
            f"  wall {float(end.get('wall_time', 'nan')):.3g} s  steps {end.get('steps', '?')}{msg}"
        )
    else:
        lines.append("status:      unknown (no 'rodrun.end' record: the run did not finish)")
    comp = ", ".join(d["compression"]) or "-"
    chunks = "?" if d["chunk_count"] is None else d["chunk_count"]
    lines.append(
        f"messages:    {d['message_count']} in {chunks} chunk{'' if chunks == 1 else 's'} ({comp}); "
        f"t = {d['start_time']:.6g} .. {d['end_time']:.6g} s (duration {d['duration']:.6g} s)"
    )
    lines.append("channels:")
    width = max((len(c["topic"]) for c in d["channels"]), default=0)
    for c in d["channels"]:
        lines.append(
            f"  {c['topic']:<{width}}  {c['message_count']:>8}  {c['schema']} ({c['message_encoding']})"
        )
    if d["attachments"]:
        lines.append("attachments:")
        for a in d["attachments"]:
            lines.append(f"  {a['name']}  {a['media_type']}  {_human_bytes(a['size_bytes'])}")
    other = {k: v for k, v in d["metadata"].items() if k not in (METADATA_RUN, METADATA_END)}
    for name, md in other.items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in md.items()))
    return "\n".join(lines)

