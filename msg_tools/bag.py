"""Run logs: a rosbag2-compatible MCAP writer and a reader that needs no rclpy.

A run log is a rosbag2 bag directory (``../shared/reference/ros2_mcap_format.md``, §1):

    <name>/metadata.yaml     rosbag2 BagMetadata version 9 (Jazzy), storage ``mcap``
    <name>/<name>_0.mcap     profile ``ros2``; one ``ros2msg`` schema per type with every dependency;
                             ``cdr`` channels whose metadata carry ``offered_qos_profiles`` (v9 YAML,
                             string enums) and ``topic_type_hash`` (RIHS01)

Messages are stored with ``log_time`` = the time the node handled them (simulation clock) in file order,
so a log is also a faithful record of the order in which the node saw commands and produced states.
The writer closes an MCAP chunk and flushes the file at least every ``flush_period`` seconds of wall
time, and rewrites ``metadata.yaml`` then, so a killed process loses at most that much; :meth:`close`
writes the summary. :class:`BagReader` reads complete logs and logs cut short by a crash (up to the last
flushed chunk).
"""
from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

__all__ = ["BagWriter", "BagReader", "WRITER_METADATA", "LogMessage", "qos_profile", "qos_yaml", "typestore",
           "RELIABLE", "LATCHED", "DISTRO"]

DISTRO = "jazzy"
#: MCAP Metadata record naming the writing process (pid, host, flush period), written first.
WRITER_METADATA = "catheter_sim_writer"
_INFINITE = {"sec": 9223372036, "nsec": 854775807}        # rmw's "infinite" duration as rosbag2 dumps it


def qos_profile(reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
                history: str = "keep_last") -> dict:
    """One offered QoS profile in rosbag2's version-9 form (string enum names)."""
    for name, v, allowed in (("reliability", reliability, ("reliable", "best_effort", "system_default")),
                             ("durability", durability, ("volatile", "transient_local", "system_default")),
                             ("history", history, ("keep_last", "keep_all", "system_default"))):
        if v not in allowed:
            raise ValueError(f"QoS {name}: must be one of {', '.join(allowed)} (got {v!r})")
    return {"history": history, "depth": int(depth), "reliability": reliability, "durability": durability,
            "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE), "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE), "avoid_ros_namespace_conventions": False}


#: What sim_node offers: state topics reliable/volatile, the vessel reliable/transient_local.
RELIABLE = qos_profile()
LATCHED = qos_profile(durability="transient_local", depth=1)


def qos_yaml(profiles: list[dict]) -> str:
    """The ``offered_qos_profiles`` channel-metadata string (a YAML list of profiles)."""
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False)


@lru_cache(maxsize=1)
def typestore():
    """The ``rosbags`` type store of ROS 2 Jazzy (message definitions, RIHS01 hashes, CDR codec)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def _schema(msgtype: str) -> tuple[bytes, str]:
    ts = typestore()
    if msgtype not in ts.fielddefs:
        raise ValueError(f"message type {msgtype!r} is not a ROS 2 Jazzy type known to rosbags")
    return ts.generate_msgdef(msgtype, ros_version=2)[0].encode(), ts.hash_rihs01(msgtype)


_WIDE = {"float64", "int64", "uint64"}


@lru_cache(maxsize=None)
def _may_have_slack(msgtype: str) -> bool:
    """Whether ``msgtype`` holds an unbounded sequence of 8-byte numbers anywhere. rclpy's serializer
    (rmw_fastrtps, Jazzy) reports such messages up to 8 bytes too long when the sequence is empty
    (e.g. a JointState with no velocity), and strict readers such as rosbags reject the tail."""
    from rosbags.typesys.store import Nodetype
    ts = typestore()

    def wide(node) -> bool:
        kind, detail = node
        if kind == Nodetype.NAME:
            return _may_have_slack(detail)
        if kind in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            inner = detail[0]
            if inner[0] == Nodetype.BASE and inner[1][0] in _WIDE and kind == Nodetype.SEQUENCE:
                return True
            return wide(inner)
        return False

    return any(wide(node) for _, node in ts.fielddefs[msgtype][1])


def exact_cdr(data: bytes, msgtype: str) -> bytes:
    """``data`` cut to the length its content actually occupies (the 4-byte header included)."""
    ts = typestore()
    msgdef = ts.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    _, pos = func(memoryview(data)[4:], 0, msgdef.cls, ts)
    return bytes(data[:4 + pos])


class BagWriter:
    """Write a run log directory. Not thread-safe; call from one thread.

    Args:
        directory: the bag directory to create. It must not exist (a run log is never overwritten);
            its parent is created if needed and must be writable.
        flush_period: wall-clock seconds between forced flushes (> 0).
        custom_data: string map stored in ``metadata.yaml`` (``custom_data``).
        compression: ``zstd`` (default), ``lz4`` or ``none`` per chunk.

    Raises:
        ValueError naming ``log_path`` when the directory exists or cannot be created/written.
    """

    def __init__(self, directory, flush_period: float = 1.0, custom_data: dict | None = None,
                 compression: str = "zstd", library: str = "catheter_sim_ros"):
        path = Path(directory).expanduser()
        if not str(directory).strip():
            raise ValueError("log_path: must be a directory name (got an empty string)")
        if path.exists():
            raise ValueError(f"log_path: {str(path)!r} already exists; a run log is never overwritten, "
                             f"give a new directory")
        if not flush_period > 0:
            raise ValueError(f"flush_period: must be > 0 s (got {flush_period!r})")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ValueError(f"compression: must be one of {', '.join(comp)} (got {compression!r})")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.mkdir()
            self._file = open(path / f"{path.name}_0.mcap", "xb")
        except OSError as exc:
            raise ValueError(f"log_path: cannot create run log {str(path)!r}: {exc.strerror or exc}") from None
        self.path = path
        self.name = path.name
        self.flush_period = float(flush_period)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._writer = Writer(self._file, compression=comp[compression])
        self._writer.start(profile=Profile.ROS2, library=library)
        # who writes the log, so that a reader can tell a log still being written from one cut short
        self._writer.add_metadata(WRITER_METADATA, {"pid": str(os.getpid()), "host": socket.gethostname(),
                                                    "flush_period_s": repr(self.flush_period)})
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, dict] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._count = 0
        self._last_flush = time.monotonic()
        self.closed = False
        self._write_metadata_yaml()

    # -- topics and messages ---------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: dict | list[dict] = RELIABLE) -> None:
        """Declare a topic (idempotent for the same type) with the QoS its publisher offers."""
        if topic in self._topics:
            if self._topics[topic]["type"] != msgtype:
                raise ValueError(f"topic {topic!r}: already logged as {self._topics[topic]['type']}")
            return
        profiles = [qos] if isinstance(qos, dict) else list(qos)
        definition, rihs = _schema(msgtype)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(msgtype, SchemaEncoding.ROS2, definition)
        cid = self._writer.register_channel(topic, MessageEncoding.CDR, self._schemas[msgtype],
                                            metadata={"offered_qos_profiles": qos_yaml(profiles),
                                                      "topic_type_hash": rihs})
        self._topics[topic] = {"id": cid, "type": msgtype, "qos": profiles, "hash": rihs, "count": 0,
                               "trim": _may_have_slack(msgtype)}

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialised message (as ``rclpy.serialization.serialize_message`` gives)."""
        if self.closed:
            raise ValueError(f"run log {str(self.path)!r} is closed")
        info = self._topics.get(topic)
        if info is None:
            raise ValueError(f"topic {topic!r}: call add_topic first")
        t = int(log_time_ns)
        if t < 0:
            raise ValueError(f"log time must be >= 0 ns (got {t})")
        data = exact_cdr(data, info["type"]) if info["trim"] else bytes(data)
        self._writer.add_message(info["id"], log_time=t, data=data,
                                 publish_time=t if publish_time_ns is None else int(publish_time_ns))
        info["count"] += 1
        self._count += 1
        self._start_ns = t if self._start_ns is None else min(self._start_ns, t)
        self._end_ns = max(self._end_ns, t)
        self.maybe_flush()

    def add_metadata(self, name: str, data: dict) -> None:
        """An MCAP Metadata record (string map), e.g. the scene and parameters of the run."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def maybe_flush(self) -> bool:
        """Flush if ``flush_period`` has passed since the last flush; returns whether it did."""
        if time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk, push it to the OS and rewrite metadata.yaml."""
        if self.closed:
            return
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._write_metadata_yaml()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the MCAP summary and the final metadata.yaml. Safe to call more than once."""
        if self.closed:
            return
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        self._write_metadata_yaml()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def message_counts(self) -> dict[str, int]:
        return {t: i["count"] for t, i in self._topics.items()}

    # -- metadata.yaml ----------------------------------------------------------------------------
    def _write_metadata_yaml(self) -> None:
        start = self._start_ns or 0
        duration = max(self._end_ns - start, 0)
        fname = f"{self.name}_0.mcap"
        info = {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t, "type": i["type"], "serialization_format": "cdr",
                                    "offered_qos_profiles": i["qos"], "type_description_hash": i["hash"]},
                 "message_count": i["count"]} for t, i in self._topics.items()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [fname],
            "files": [{"path": fname, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": self._count}],
            "custom_data": self.custom_data or None,
            "ros_distro": DISTRO,
        }
        tmp = self.path / ".metadata.yaml.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            yaml.safe_dump({"rosbag2_bagfile_information": info}, fh, sort_keys=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path / "metadata.yaml")


@dataclass(frozen=True)
class LogMessage:
    topic: str
    msgtype: str
    log_time: int           # ns
    publish_time: int       # ns
    data: bytes             # CDR with its 4-byte encapsulation header

    def decode(self):
        """The message as a ``rosbags`` dataclass (same field names as the rclpy message)."""
        return typestore().deserialize_cdr(self.data, self.msgtype)


class BagReader:
    """Read a run log (bag directory or a bare ``.mcap``) in file order, without rclpy.

    A log cut short by a crash (no MCAP footer) reads up to its last complete record; ``complete``
    tells which it was and ``error`` why not. ``metadata`` holds the MCAP Metadata records (name ->
    string map) and ``topics`` maps topic -> dict(type, qos (list of profiles), count, hash). Opening
    scans the file once; :meth:`messages` streams it again, so memory does not grow with the log."""

    def __init__(self, path):
        p = Path(path)
        if p.is_dir():
            files = sorted(p.glob("*.mcap"))
            if not files:
                raise ValueError(f"run log {str(p)!r}: no .mcap file in the directory")
            self.files = files
        elif p.is_file() and p.suffix == ".mcap":
            self.files = [p]
        else:
            raise ValueError(f"run log {str(p)!r}: not a bag directory or .mcap file")
        self.path = p
        self.complete = True
        self.error = ""
        self.metadata: dict[str, dict] = {}
        self.topics: dict[str, dict] = {}
        self.start_time = 0         # ns, first and last log time
        self.end_time = 0
        first = None
        for msg in self._read(scan=True):
            first = msg.log_time if first is None else min(first, msg.log_time)
            self.end_time = max(self.end_time, msg.log_time)
        self.start_time = first or 0

    def _records(self, f: Path, scan: bool):
        with open(f, "rb") as fh:
            try:
                yield from StreamReader(fh, skip_magic=False).records
            except Exception as exc:  # noqa: BLE001 - a torn tail (struct, zstd, mcap errors) ends the log
                if scan:
                    detail = f": {exc}" if str(exc) else ""
                    self.error = (f"{f.name}: the file ends inside a record ({type(exc).__name__}{detail}); "
                                  f"read up to the last complete one")

    def _read(self, scan: bool = False, wanted=None):
        for f in self.files:
            schemas, channels = {}, {}
            complete = False
            for rec in self._records(f, scan):
                if isinstance(rec, Message):
                    topic = channels[rec.channel_id]
                    if scan:
                        self.topics[topic]["count"] += 1
                    if wanted is None or topic in wanted:
                        yield LogMessage(topic, self.topics[topic]["type"], rec.log_time, rec.publish_time, rec.data)
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                    if scan and rec.topic not in self.topics:
                        sch = schemas.get(rec.schema_id)
                        qos = yaml.safe_load(rec.metadata.get("offered_qos_profiles", "") or "[]") or []
                        self.topics[rec.topic] = {"type": sch.name if sch else "", "qos": qos, "count": 0,
                                                  "hash": rec.metadata.get("topic_type_hash", "")}
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Metadata) and scan:
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    complete = True
            if scan and not complete:
                self.complete = False
                self.error = self.error or f"{f.name}: no MCAP footer (the writer did not finish the file)"

    def messages(self, topics=None):
        """Messages in file order (an iterator), optionally only those on ``topics``."""
        return self._read(wanted=None if topics is None else set(topics))
