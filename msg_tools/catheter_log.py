"""``catheter_log``: inspect, export, plot, replay and verify sim_node run logs.

    catheter_log info    RUN                          # topics, counts, QoS, scene, parameters, completeness
    catheter_log export  RUN -o OUT [--format csv|npz] # tip path, joints, base wrench, contacts, commands
    catheter_log export  RUN -o D.npz --format dataset --target ICA   # (observation, action) pairs
    catheter_log plot    RUN -o run.png               # tip path in the vessel, insertion/rotation, base force
    catheter_log replay  RUN [--rate 1] [--loop] [--clock] [--topics T ...]   # needs rclpy
    catheter_log verify  RUN [--tolerance 1e-9]       # re-simulate from the logged commands and compare
    catheter_log score   RUN [--target ICA|x,y,z]     # skill metrics: success, time, path, forces, contacts

RUN is a bag directory (or its .mcap). Everything except ``replay`` works without rclpy. Exit status:
0 ok, 1 verification failed, 2 bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from .bag import WRITER_METADATA, BagReader

__all__ = ["main", "verify_log", "export_log", "plot_log", "log_info", "log_tables", "completeness", "RunLog",
           "TABLE_COLUMNS", "COMMAND_KINDS", "score_log", "dataset_from_log", "export_dataset"]


class RunLog:
    """A run log with the sim_node metadata decoded (scene, parameters, topic names)."""

    def __init__(self, path):
        self.reader = BagReader(path)
        meta = self.reader.metadata.get("catheter_sim")
        self.meta = meta or {}
        self.parameters = yaml.safe_load(meta["parameters"]) if meta else {}
        self.topics = json.loads(meta["topics"]) if meta else {}
        self.commands = json.loads(meta["commands"]) if meta else {}
        if not meta:   # a log from another recorder: fall back to the default names
            self.topics = {k: f"/catheter_sim/{k}" for k in ("poses", "tip_pose", "joint_states", "base_wrench",
                                                             "tip_wrench", "contacts", "markers", "vessel_markers")}
            self.commands = {"cmd_vel": "/catheter_sim/cmd_vel", "cmd_position": "/catheter_sim/cmd_position",
                             "events": "/catheter_sim/events"}

    @property
    def origin_ns(self) -> int:
        """Log time (ns) of simulated time 0: the node's ``origin_ns`` (the wall time it started at, or 0 on
        its own clock); for logs of other recorders, the first message."""
        return int(self.meta["origin_ns"]) if "origin_ns" in self.meta else int(self.reader.start_time)

    def decoded(self, key: str):
        """(run time s, message) pairs of a state topic (``poses``, ``tip_pose``, ...) or command key; run
        time is the log time since :attr:`origin_ns`, i.e. the simulated time of the run."""
        topic = self.topics.get(key) or self.commands.get(key)
        origin = self.origin_ns
        return [((m.log_time - origin) * 1e-9, m.decode()) for m in self.reader.messages([topic])]


# -- info ---------------------------------------------------------------------------------------------
#: A log whose file changed less than this many flush periods ago counts as being written (the node flushes
#: at least once a second, even while paused).
LIVE_FLUSH_PERIODS = 3.0


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:          # exists, owned by someone else
        return True
    return True


def completeness(reader: BagReader, now: float | None = None) -> str:
    """``yes``, or why the log has no end: still being written by a live process, or truncated (the
    writer was killed or crashed), with what the reader could read."""
    if reader.complete:
        return "yes"
    now = time.time() if now is None else now
    age = now - max(f.stat().st_mtime for f in reader.files)
    writer = reader.metadata.get(WRITER_METADATA, {})
    period = float(writer.get("flush_period_s", 1.0))
    here = writer.get("host") == socket.gethostname()
    alive = here and writer.get("pid", "").isdigit() and _process_alive(int(writer["pid"]))
    if age <= LIVE_FLUSH_PERIODS * period and (alive or not here):
        who = f"pid {writer['pid']}" if alive else f"host {writer.get('host', '?')}"
        return (f"NO: still being written ({who}, last flush {age:.1f} s ago); read up to that flush; "
                f"run again for more, or after the node stops for the finished log")
    if alive:
        return (f"NO: the writer (pid {writer['pid']}) is running but has not flushed for {age:.0f} s (hung?); "
                f"read up to its last flush ({reader.error})")
    return (f"NO: truncated - the writer stopped without finishing the file (killed or crashed); read up to "
            f"its last flush, {age:.0f} s ago ({reader.error})")


def log_info(path) -> str:
    log = RunLog(path)
    r = log.reader
    lines = [f"run log      {r.path}",
             f"complete     {completeness(r)}",
             f"duration     {(r.end_time - r.start_time) * 1e-9:.3f} s (log time {r.start_time * 1e-9:.3f} .. "
             f"{r.end_time * 1e-9:.3f} s)",
             f"messages     {sum(t['count'] for t in r.topics.values())}"]
    if log.meta:
        lines.append(f"scene        {log.meta.get('scene_name')} ({log.meta.get('scene_path')})")
        lines.append("parameters   " + ", ".join(f"{k}={v}" for k, v in log.parameters.items()))
    lines.append("topics")
    width = max((len(t) for t in r.topics), default=10)
    for topic, info in r.topics.items():
        qos = info["qos"][0] if info["qos"] else {}
        lines.append(f"  {topic:<{width}}  {info['count']:>7}  {info['type']:<36} "
                     f"{qos.get('reliability', '?')}/{qos.get('durability', '?')}")
    return "\n".join(lines)


# -- export ---------------------------------------------------------------------------------------------
#: ``kind`` column of commands.csv.
COMMAND_KINDS = {0: "cmd_vel (rate command: insertion_rate, rotation_rate)",
                 1: "cmd_position (absolute targets: insertion, rotation)"}
#: table -> ((column, unit, meaning), ...): what export writes and export.yaml documents.
TABLE_COLUMNS = {
    "tip": (("t", "s", "run time (simulated time since the run started)"),
            ("x", "m", "tip position, world frame"), ("y", "m", ""), ("z", "m", "")),
    "joints": (("t", "s", "run time"), ("insertion", "m", "inserted length"),
               ("rotation", "rad", "base rotation"), ("insertion_rate", "m/s", "device insertion speed"),
               ("rotation_rate", "rad/s", "device rotation speed"),
               ("axial_force", "N", "force the catheter applies on the device along the insertion axis"),
               ("axial_torque", "N m", "torque the catheter applies on the device about the insertion axis")),
    "base_wrench": (("t", "s", "run time"),
                    ("fx", "N", "wrench the catheter applies at the insertion point, world axes"),
                    ("fy", "N", ""), ("fz", "N", ""), ("tx", "N m", ""), ("ty", "N m", ""), ("tz", "N m", "")),
    "contacts": (("t", "s", "run time"), ("x", "m", "contact node position, world frame"), ("y", "m", ""),
                 ("z", "m", ""), ("fx", "N", "force of the wall on the catheter"), ("fy", "N", ""),
                 ("fz", "N", ""), ("gap", "m", "penetration depth (> 0 inside the wall)")),
    "commands": (("t", "s", "run time the node received the command"),
                 ("kind", "", "; ".join(f"{k} = {v}" for k, v in COMMAND_KINDS.items())),
                 ("insertion_rate", "m/s", "as sent (before clamping); NaN for cmd_position"),
                 ("rotation_rate", "rad/s", "as sent; NaN for cmd_position"),
                 ("insertion", "m", "target; NaN for cmd_vel or when the message gave none"),
                 ("rotation", "rad", "target; NaN for cmd_vel or when the message gave none")),
}


def log_tables(log: RunLog) -> dict[str, tuple[list[str], np.ndarray]]:
    """table name -> (column names, (rows, columns) float array), columns as in :data:`TABLE_COLUMNS`,
    times in run time (s since :attr:`RunLog.origin_ns`)."""
    from .convert import contacts_from_cloud, targets_from_joint_state
    rows_of = {}
    rows_of["tip"] = [(t, m.pose.position.x, m.pose.position.y, m.pose.position.z)
                      for t, m in log.decoded("tip_pose")]
    # the first two joints: the one device's, or a coaxial scene's outermost instrument's
    rows_of["joints"] = [(t, *m.position[:2], *m.velocity[:2], *m.effort[:2]) for t, m in log.decoded("joint_states")]
    rows_of["base_wrench"] = [(t, m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                               m.wrench.torque.y, m.wrench.torque.z) for t, m in log.decoded("base_wrench")]
    rows = []
    for t, m in log.decoded("contacts"):
        c = contacts_from_cloud(m)
        rows.extend(np.column_stack((np.full(c.shape[0], t), c)).tolist())
    rows_of["contacts"] = rows
    rows = []
    nan = math.nan
    for t, m in log.decoded("cmd_vel"):
        rows.append((t, 0, m.linear.x, m.angular.x, nan, nan))
    for t, m in log.decoded("cmd_position"):
        try:
            tg = targets_from_joint_state(m)
        except ValueError:
            tg = {}
        rows.append((t, 1, nan, nan, tg.get("insertion", nan), tg.get("rotation", nan)))
    rows.sort(key=lambda r: r[0])
    rows_of["commands"] = rows
    tables = {}
    for name, columns in TABLE_COLUMNS.items():
        cols = [c[0] for c in columns]
        tables[name] = (cols, np.array(rows_of[name], dtype=float).reshape(-1, len(cols)))
    return tables


def _export_info(log: RunLog, files: dict[str, str]) -> dict:
    """What export.yaml says: the time origin, the source log and every column's unit and meaning."""
    origin = log.origin_ns
    return {
        "source": str(log.reader.path),
        "scene": log.meta.get("scene_name", ""),
        "time": {"column": "t", "unit": "s", "meaning": "run time: log time minus origin_ns (simulated time)",
                 "origin_ns": origin,
                 "origin_utc": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(origin * 1e-9))
                 + f".{origin % 1_000_000_000:09d}Z" if origin else "simulation clock (no wall-clock origin)"},
        "tables": {name: {"file": files[name],
                          "columns": [{"name": c, "unit": u, **({"meaning": m} if m else {})}
                                      for c, u, m in TABLE_COLUMNS[name]]}
                   for name in TABLE_COLUMNS},
        "legends": {"commands.kind": {k: v.split(" (")[0] for k, v in COMMAND_KINDS.items()}},
    }


def export_log(path, output, fmt: str = "csv") -> list[Path]:
    """Write CSV files into the directory ``output`` (tip.csv, joints.csv, base_wrench.csv, contacts.csv,
    commands.csv) plus ``export.yaml`` (the time origin, units, meanings and the ``kind`` legend), or one
    ``.npz`` holding ``<table>`` arrays, ``<table>_columns`` and ``export_yaml`` (the same text). Times are
    run time in seconds since the run started (``origin_ns`` in export.yaml gives the absolute stamp)."""
    log = RunLog(path)
    tables = log_tables(log)
    out = Path(output)
    if fmt == "npz":
        out.parent.mkdir(parents=True, exist_ok=True)
        target = out if out.suffix == ".npz" else out.with_suffix(out.suffix + ".npz")
        arrays = {}
        for name, (cols, data) in tables.items():
            arrays[name] = data
            arrays[name + "_columns"] = np.array(cols)
        info = _export_info(log, {name: f"{target.name}:{name}" for name in tables})
        arrays["export_yaml"] = np.array(yaml.safe_dump(info, sort_keys=False))
        np.savez(out, **arrays)
        return [target]
    if fmt != "csv":
        raise ValueError(f"--format: must be csv or npz (got {fmt!r})")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (cols, data) in tables.items():
        f = out / f"{name}.csv"
        np.savetxt(f, data, delimiter=",", header=",".join(cols), comments="", fmt="%.17g")
        written.append(f)
    info_file = out / "export.yaml"
    info_file.write_text(yaml.safe_dump(_export_info(log, {name: f"{name}.csv" for name in tables}),
                                        sort_keys=False, allow_unicode=True), encoding="utf-8")
    written.append(info_file)
    return written


# -- plot -------------------------------------------------------------------------------------------------
def _vessel_branches(log: RunLog):
    """Named centrelines of the run's vessel when it is a built-in anatomy (a builder type in the scene, or a
    blob set written from one: its ``# name:`` line), else []; for labelling plots."""
    from catheter_sim_ros import vessels
    try:
        vessel = (yaml.safe_load(log.meta.get("scene_yaml", "")) or {}).get("vessel") or {}
        kind, name = vessel.get("type"), None
        if kind in vessels.ANATOMY_BUILDERS:
            name = kind + (f"_{vessel['arch_type']}" if "arch_type" in vessel else "")
        elif kind == "blobs" and vessel.get("path"):
            blob_file = Path(log.meta.get("scene_base_dir", ".")) / vessel["path"]
            with open(blob_file, encoding="utf-8") as fh:
                for line in fh:
                    if not line.startswith("#"):
                        break
                    if line.startswith("# name:"):
                        name = line.split(":", 1)[1].strip()
        return vessels.named_branches(name) if name else []
    except (OSError, ValueError, TypeError, AttributeError, yaml.YAMLError):
        return []     # a label is a courtesy: a moved log or a foreign scene just has none


def plot_log(path, output) -> Path:
    """PNG with the tip path over the vessel wall (projected on the two world axes along which the vessel
    extends most, labelled; start and end marked; branch names of built-in anatomies), the insertion and
    rotation over time, and the base force over time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = RunLog(path)
    t = log_tables(log)
    tip = t["tip"][1]
    joints = t["joints"][1]
    wrench = t["base_wrench"][1]
    wall = np.zeros((0, 3))
    vm = log.decoded("vessel_markers")
    if vm and vm[0][1].markers:
        pts = vm[0][1].markers[0].points
        wall = np.array([[p.x, p.y, p.z] for p in pts[::3]], dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    title = "tip path in the vessel"
    if tip.shape[0] >= 1:
        xyz = tip[:, 1:]
        # a world plane (not a fitted one), so the axes mean something: the two along which the vessel (or
        # the tip path without one) extends most; the third is the depth, hidden
        ref = wall if wall.shape[0] >= 3 else xyz
        i, j = sorted(np.argsort(np.ptp(ref, axis=0))[::-1][:2])
        hidden = "xyz"[3 - i - j]
        if wall.size:
            ax.scatter(wall[:, i] * 1e3, wall[:, j] * 1e3, s=0.2, c="0.75", label="vessel wall")
        ax.plot(xyz[:, i] * 1e3, xyz[:, j] * 1e3, "b-", lw=1.5, label="tip path")
        ax.plot(xyz[0, i] * 1e3, xyz[0, j] * 1e3, "s", color="green", label="start")
        ax.plot(xyz[-1, i] * 1e3, xyz[-1, j] * 1e3, "o", color="orange", label="end")
        for branch in _vessel_branches(log):
            end = branch.points[-1]
            ax.annotate(branch.name.replace("_", " "), (end[i] * 1e3, end[j] * 1e3), fontsize=8,
                        color="0.3", ha="center", va="bottom")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best", fontsize=8)
        ax.set_xlabel(f"world {'xyz'[i]} (mm)")
        ax.set_ylabel(f"world {'xyz'[j]} (mm)")
        title += f" (world {'xyz'[i]}-{'xyz'[j]} plane, {hidden} hidden)"
    ax.set_title(title, fontsize=10)
    ax = axes[1]
    if joints.size:
        tt = joints[:, 0]
        ax.plot(tt, joints[:, 1] * 1e3, "b-", label="insertion (mm)")
        ax.set_ylabel("insertion (mm)", color="b")
        ax2 = ax.twinx()
        ax2.plot(tt, joints[:, 2], "r-", label="rotation (rad)")
        ax2.set_ylabel("rotation (rad)", color="r")
    ax.set_xlabel("run time (s)")
    ax.set_title("device")
    ax = axes[2]
    if wrench.size:
        tt = wrench[:, 0]
        ax.plot(tt, np.linalg.norm(wrench[:, 1:4], axis=1) * 1e3, "k-", label="|F| base")
        if joints.size and joints.shape[0] == wrench.shape[0]:
            ax.plot(tt, joints[:, 5] * 1e3, "g--", label="axial force")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("run time (s)")
    ax.set_ylabel("mN")
    ax.set_title("force the catheter applies on the device")
    fig.suptitle(f"{log.meta.get('scene_name', '')} - {Path(log.reader.path).name}")
    fig.tight_layout()
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


# -- verify -----------------------------------------------------------------------------------------------
def verify_log(path, tolerance: float = 1e-9) -> dict:
    """Re-simulate a run from its scene, parameters and logged commands/events, in the order the node
    handled them, and compare every logged ``~/poses`` and ``~/tip_pose`` with the re-simulated state.

    Returns dict(ok, ticks, max_position_error (m), max_orientation_error, worst_time (s), message)."""
    from catheter_sim_ros.session import CommandError, Limits, Session, build_simulation

    from .convert import instrument_targets_from_joint_state, positions_from_pose_array, resample, stamp_ns

    log = RunLog(path)
    if not log.meta:
        raise ValueError(f"run log {str(path)!r}: no 'catheter_sim' metadata record; not a sim_node log")
    p = log.parameters
    scene = yaml.safe_load(log.meta["scene_yaml"])
    sim = build_simulation(scene, p.get("solver", ""), base_dir=log.meta.get("scene_base_dir"))
    session = Session(sim, p["rate"], Limits(p["max_insertion_speed"], p["max_rotation_speed"], p["cmd_timeout"]))
    origin = int(log.meta.get("origin_ns", 0))
    points = int(p["output_points"])
    cv, cp, ev = log.commands["cmd_vel"], log.commands["cmd_position"], log.commands["events"]
    # a coaxial scene's instruments: their own cmd_vel topics (topic -> name)
    instrument_cv = {topic: name for name, topic in log.commands.get("instrument_cmd_vel", {}).items()}
    instruments = sim.instrument_names
    poses, tip = log.topics["poses"], log.topics["tip_pose"]
    worst = dict(position=0.0, orientation=0.0, time=0.0, first=None)
    ticks = 0
    state = session.state
    problems = []

    def note(err_p, err_q, when):
        if err_p > tolerance and worst["first"] is None:
            worst["first"] = (when, ticks)
        if err_p > worst["position"]:
            worst.update(position=err_p, time=when)
        worst["orientation"] = max(worst["orientation"], err_q)

    for m in log.reader.messages([cv, cp, ev, poses, tip, *instrument_cv]):
        msg = m.decode()
        if m.topic == cv or m.topic in instrument_cv:
            try:
                session.rate_command(msg.linear.x, msg.angular.x, instrument=instrument_cv.get(m.topic))
            except CommandError:
                pass
        elif m.topic == cp:
            try:
                session.position_commands(instrument_targets_from_joint_state(msg, instruments))
            except (CommandError, ValueError):
                pass
        elif m.topic == ev:
            event = json.loads(msg.data)
            if event.get("event") == "reset":
                session.reset()
            elif event.get("event") == "parameters":
                values = event.get("values", {})
                limits = {k: v for k, v in values.items()
                          if k in ("cmd_timeout", "max_insertion_speed", "max_rotation_speed")}
                if limits:
                    session.set_limits(**limits)
                points = int(values.get("output_points", points))
        elif m.topic == poses:
            state = session.step()
            ticks += 1
            expected_ns = origin + int(round(session.time * 1e9))
            if stamp_ns(msg.header.stamp) != expected_ns:
                problems.append(f"tick {ticks}: logged stamp {stamp_ns(msg.header.stamp)} ns, re-simulated "
                                f"{expected_ns} ns (ticks out of step)")
                break
            pos, quat = resample(state.arc_length, state.positions, state.rotations, points)
            lp, lq = positions_from_pose_array(msg)
            if lp.shape != pos.shape:
                problems.append(f"tick {ticks}: {lp.shape[0]} logged poses, {pos.shape[0]} re-simulated")
                break
            dq = np.minimum(np.linalg.norm(lq - quat, axis=1), np.linalg.norm(lq + quat, axis=1))
            note(float(np.max(np.linalg.norm(lp - pos, axis=1))), float(dq.max()), session.time)
        elif m.topic == tip and ticks:
            d = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z]) - state.positions[-1]
            note(float(np.linalg.norm(d)), 0.0, session.time)
    ok = not problems and ticks > 0 and worst["position"] <= tolerance
    if ticks == 0 and not problems:
        problems.append("the log holds no ~/poses messages")
    message = "; ".join(problems) if problems else (
        f"largest pose difference {worst['position']:.3e} m (tolerance {tolerance:g} m) at t = "
        f"{worst['time']:.3f} s; orientation {worst['orientation']:.3e}"
        + (f"; first above tolerance at t = {worst['first'][0]:.3f} s (tick {worst['first'][1]})"
           if worst["first"] else ""))
    return dict(ok=ok, ticks=ticks, max_position_error=worst["position"],
                max_orientation_error=worst["orientation"], worst_time=worst["time"], message=message,
                first_divergence=worst["first"],
                complete=log.reader.complete)


# -- score --------------------------------------------------------------------------------------------------
def _log_scene(log: RunLog):
    from catheter_sim_ros.scene import scene_from_dict
    return scene_from_dict(yaml.safe_load(log.meta["scene_yaml"]), base_dir=log.meta.get("scene_base_dir"))


def log_target(log: RunLog, target):
    """(target point (3,) or None, centreline path length from the insertion point or None) of ``target`` in the
    run's scene: a branch name of its vessel, a point (3 numbers, or "x,y,z"), or None
    (:func:`catheter_sim_ros.vessel_graph.scene_target`)."""
    from catheter_sim_ros.vessel_graph import scene_target
    if target is None or target == "":
        return None, None
    if not log.meta:
        raise ValueError("score: the log has no 'catheter_sim' metadata record, so no scene to find targets in")
    try:
        return scene_target(_log_scene(log), target)
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None


def score_log(path, target=None, goal_radius: float | None = None, force_threshold: float | None = None,
              until: float | None = None):
    """Skill metrics (:class:`catheter_sim_ros.skill_metrics.SkillMetrics`) of a recorded run, from its logged
    ``~/tip_pose``, ``~/tip_wrench`` and ``~/contacts`` of each tick (joined by their stamps), for ``target``
    (a branch name, a point, or None: no success or path ratio), as sim_node's ``~/skill_metrics`` computes
    them live: over the attempt since the last reset, the fluoroscopy on while ``fluoroscopy_rate`` > 0 (the
    logged parameter changes), up to run time ``until`` (s; default the end)."""
    from catheter_sim_ros.skill_metrics import DEFAULT_FORCE_THRESHOLD, DEFAULT_GOAL_RADIUS, SkillMeter

    from .convert import contacts_from_cloud, stamp_ns
    log = RunLog(path)
    point, length = log_target(log, target)
    meter = SkillMeter(point, DEFAULT_GOAL_RADIUS if goal_radius is None else goal_radius,
                       DEFAULT_FORCE_THRESHOLD if force_threshold is None else force_threshold, length)
    tips, wrenches, contacts, events = {}, {}, {}, []
    keys = {log.topics["tip_pose"]: "tip", log.topics["tip_wrench"]: "wrench", log.topics["contacts"]: "contacts",
            log.commands["events"]: "event"}
    for m in log.reader.messages(list(keys)):
        kind = keys[m.topic]
        msg = m.decode()
        if kind == "event":
            events.append((m.log_time, json.loads(msg.data)))
            continue
        ns = stamp_ns(msg.header.stamp)
        if kind == "tip":
            p = msg.pose.position
            tips[ns] = (p.x, p.y, p.z)
        elif kind == "wrench":
            f = msg.wrench.force
            wrenches[ns] = (f.x, f.y, f.z)
        else:
            contacts[ns] = contacts_from_cloud(msg)[:, 3:6]
    if not tips:
        raise ValueError(f"run log {str(path)!r}: no ~/tip_pose messages to score")
    origin = log.origin_ns
    empty = np.zeros((0, 3))
    fluoroscopy = float(log.parameters.get("fluoroscopy_rate", 0.0)) > 0
    # an event logged at a tick's stamp came after that tick (the node logs it at the current time)
    timeline = sorted([(ns, 0, None) for ns in tips] + [(ns, 1, e) for ns, e in events], key=lambda x: x[:2])
    for ns, kind, event in timeline:
        t = (ns - origin) * 1e-9
        if until is not None and t > until + 1e-12:
            break
        if kind == 1:
            if event.get("event") == "reset":
                meter.reset()
            elif event.get("event") == "parameters" and "fluoroscopy_rate" in event.get("values", {}):
                fluoroscopy = float(event["values"]["fluoroscopy_rate"]) > 0
            continue
        meter.update(t, tips[ns], wrenches.get(ns, (0.0, 0.0, 0.0)), contacts.get(ns, empty), fluoroscopy)
    return meter.result()


def _x_axis(q: np.ndarray) -> np.ndarray:
    """First column of the rotation of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)])


def dataset_from_log(path, target=None, control_period: float = 0.1, normalize_actions: bool = False) -> dict:
    """(observation, action) pairs of a recorded run in ``CatheterNav-v0``'s spaces, for imitation learning.

    The run is cut into control periods of ``control_period`` s (a whole number of the node's ticks); each pair is
    the observation at the start of a period (from the logged ``~/poses``, ``~/tip_pose``, ``~/joint_states`` and
    ``~/base_wrench`` of that tick, built by the environment for ``target``; the tracking points interpolate the
    ``output_points`` frames of ``~/poses``) and the action over the period (the device's mean insertion and
    rotation speed in its ticks: the commands as the device followed them, within the limits). A reset starts a
    new episode. Returns
    ``observations`` (key -> (n, ...) float32), ``actions`` (n, 1, 2) float32, ``times`` (n,) s, ``episodes``
    (n,) int and the ``env`` the spaces are those of."""
    from catheter_sim_ros.nav_env import CatheterNavEnv

    from .convert import positions_from_pose_array, stamp_ns
    log = RunLog(path)
    if not log.meta:
        raise ValueError(f"run log {str(path)!r}: no 'catheter_sim' metadata record; not a sim_node log")
    scene = _log_scene(log)
    rate = float(log.parameters["rate"])
    per = int(round(control_period * rate))
    if per < 1 or abs(per / rate - control_period) > 1e-9 * max(control_period, 1.0):
        raise ValueError(f"--control-period: must be a whole number of the run's {1.0 / rate:g} s ticks "
                         f"(got {control_period!r})")
    point, _ = log_target(log, target)
    if point is None:
        raise ValueError("--target: a dataset needs the target the run aimed at (a branch name or x,y,z)")
    env = CatheterNavEnv(scene=scene, target=[float(v) for v in point], control_period=per / rate,
                         tick=1.0 / rate, normalize_actions=normalize_actions)
    if env.n_instruments > 1:
        raise ValueError("export --format dataset: runs of coaxial scenes are not supported yet (one action row "
                         "per instrument needs each instrument's commands, which the dataset builder does not read)")
    env.reset(seed=0)
    topics = {log.topics[k]: k for k in ("poses", "tip_pose", "joint_states", "base_wrench")}
    topics[log.commands["events"]] = "events"
    ticks: dict[int, dict] = {}
    resets = []
    for m in log.reader.messages(list(topics)):
        kind = topics[m.topic]
        msg = m.decode()
        if kind == "events":
            if json.loads(msg.data).get("event") == "reset":
                resets.append(m.log_time)
            continue
        entry = ticks.setdefault(stamp_ns(msg.header.stamp), {})
        if kind == "poses":
            entry["positions"] = positions_from_pose_array(msg)[0]
        elif kind == "tip_pose":
            o = msg.pose.orientation
            entry["tip_direction"] = _x_axis(np.array([o.x, o.y, o.z, o.w]))
        elif kind == "joint_states":
            entry["device"] = (msg.position[0], msg.position[1])
            entry["speed"] = (msg.velocity[0], msg.velocity[1])
        else:
            f, t = msg.wrench.force, msg.wrench.torque
            entry["wrench"] = (f.x, f.y, f.z, t.x, t.y, t.z)
    stamps = [ns for ns in sorted(ticks) if len(ticks[ns]) == 5]
    # episodes: the ticks between resets, each cut into whole control periods
    episode = np.searchsorted(np.array(sorted(resets), dtype=np.int64), np.array(stamps, dtype=np.int64),
                              side="left")
    limits = env._limits
    obs, actions, times, episodes = {}, [], [], []
    for e in np.unique(episode):
        run = [stamps[i] for i in np.flatnonzero(episode == e)]
        last = np.zeros((1, 2))
        for start in range(0, len(run) - per, per):
            tick = ticks[run[start]]
            pos = tick["positions"]
            arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))))
            o = env.observe(arc, pos, tick["tip_direction"], tick["device"][0], tick["device"][1], tick["wrench"],
                            last / limits if normalize_actions else last)
            speed = np.mean([ticks[ns]["speed"] for ns in run[start + 1:start + per + 1]], axis=0).reshape(1, 2)
            action = np.clip(speed / limits if normalize_actions else speed, env.action_space.low,
                             env.action_space.high)
            for k, v in o.items():
                obs.setdefault(k, []).append(v)
            actions.append(action.astype(np.float32))
            times.append((run[start] - log.origin_ns) * 1e-9)
            episodes.append(int(e))
            last = speed
    if not actions:
        raise ValueError(f"run log {str(path)!r}: shorter than one control period of {control_period:g} s")
    return {"observations": {k: np.stack(v) for k, v in obs.items()}, "actions": np.stack(actions),
            "times": np.array(times), "episodes": np.array(episodes), "env": env}


def export_dataset(path, output, target=None, control_period: float = 0.1, normalize_actions: bool = False) -> Path:
    """:func:`dataset_from_log` as one ``.npz``: ``obs_<key>`` arrays, ``actions``, ``times``, ``episodes`` and
    ``spaces_yaml`` (the observation and action spaces: shapes, dtypes and bounds)."""
    data = dataset_from_log(path, target, control_period, normalize_actions)
    env = data["env"]
    out = Path(output)
    out = out if out.suffix == ".npz" else out.with_suffix(out.suffix + ".npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    space = (lambda b: {"shape": list(b.shape), "dtype": str(b.dtype), "low": b.low.tolist(), "high": b.high.tolist()})
    info = {"source": str(Path(path)), "env": "catheter_sim_ros:CatheterNav-v0", "control_period_s": control_period,
            "normalize_actions": normalize_actions, "target": [float(v) for v in env.target_point],
            "action": "mean device speed over the period: [insertion m/s, rotation rad/s]"
                      + (" / the speed limits" if normalize_actions else ""),
            "observation_space": {k: space(b) for k, b in env.observation_space.spaces.items()},
            "action_space": space(env.action_space)}
    np.savez_compressed(out, **{f"obs_{k}": v for k, v in data["observations"].items()}, actions=data["actions"],
                        times=data["times"], episodes=data["episodes"],
                        spaces_yaml=np.array(yaml.safe_dump(info, sort_keys=False)))
    return out


def format_metrics(m) -> str:
    """The metrics as aligned lines, in SI units with the unit named."""
    nan = (lambda v: "n/a" if v != v else None)
    lines = [f"success                    {'yes' if m.success else 'no'}",
             f"time to target             {nan(m.time_to_target) or f'{m.time_to_target:.3f} s'}",
             f"duration                   {m.duration:.3f} s",
             f"tip path length            {m.tip_path_length * 1e3:.1f} mm",
             f"path ratio                 {nan(m.path_ratio) or f'{m.path_ratio:.3f}'}",
             f"tip force max / mean       {m.max_tip_force * 1e3:.2f} / {m.mean_tip_force * 1e3:.2f} mN",
             f"wall force max / mean      {m.max_wall_force * 1e3:.2f} / {m.mean_wall_force * 1e3:.2f} mN",
             f"time above {m.force_threshold * 1e3:.0f} mN          {m.time_above_force_threshold:.3f} s",
             f"wall contacts              {m.wall_contacts}",
             f"fluoroscopy time           {m.fluoroscopy_time:.3f} s"]
    return "\n".join(lines)


# -- replay -------------------------------------------------------------------------------------------------
def replay_log(path, rate: float = 1.0, loop: bool = False, clock: bool = False, topics=None,
               start_delay: float = 1.0) -> int:
    """Republish a log's topics with their recorded QoS at the recorded timing (scaled by ``rate``).
    The log-only events topic is skipped. Returns the number of messages published."""
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from .convert import clock as clock_msg

    log = RunLog(path)
    skip = {log.commands.get("events")}
    if clock:
        skip.add("/clock")
    wanted = [t for t in log.reader.topics if t not in skip and (not topics or t in topics)]
    if not wanted:
        raise ValueError("replay: no topics to publish (check --topics)")
    rclpy.init()
    node = rclpy.create_node("catheter_log_replay")
    pubs = {}
    try:
        for topic in wanted:
            info = log.reader.topics[topic]
            pkg, _, name = info["type"].split("/")
            mtype = getattr(importlib.import_module(f"{pkg}.msg"), name)
            q = info["qos"][0] if info["qos"] else {}
            qos = QoSProfile(
                depth=max(int(q.get("depth", 10)), 1),
                history=HistoryPolicy.KEEP_ALL if q.get("history") == "keep_all" else HistoryPolicy.KEEP_LAST,
                reliability=ReliabilityPolicy.BEST_EFFORT if q.get("reliability") == "best_effort"
                else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if q.get("durability") == "transient_local"
                else DurabilityPolicy.VOLATILE)
            pubs[topic] = node.create_publisher(mtype, topic, qos)
        clock_pub = node.create_publisher(Clock, "/clock", 10) if clock else None
        messages = list(log.reader.messages(wanted))
        order = sorted(range(len(messages)), key=lambda i: messages[i].log_time)
        published = 0
        time.sleep(start_delay)                    # let subscribers match before the first message
        while True:
            t0_log = messages[order[0]].log_time if order else 0
            t0 = time.monotonic()
            for i in order:
                m = messages[i]
                due = t0 + (m.log_time - t0_log) * 1e-9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if clock_pub is not None:
                    clock_pub.publish(clock_msg(m.log_time))
                pubs[m.topic].publish(m.data)
                published += 1
            if not loop or not rclpy.ok():
                break
        time.sleep(0.5)                            # let the last messages leave
        return published
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# -- command line -----------------------------------------------------------------------------------------
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="catheter_log", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="summarise a run log")
    p.add_argument("log")
    p = sub.add_parser("export", help="tip path, joints, base wrench, contacts, commands as CSV or NPZ")
    p.add_argument("log")
    p.add_argument("-o", "--output", required=True, help="directory (csv) or file (npz, dataset)")
    p.add_argument("--format", choices=("csv", "npz", "dataset"), default="csv",
                   help="dataset: (observation, action) pairs in CatheterNav-v0's spaces (.npz; needs --target)")
    p.add_argument("--target", default="", help="dataset: the run's target, a branch name or x,y,z in m")
    p.add_argument("--control-period", type=float, default=0.1, help="dataset: seconds per action")
    p.add_argument("--normalize-actions", action="store_true", help="dataset: actions in [-1, 1]")
    p = sub.add_parser("plot", help="PNG of the tip path, the device motion and the base force")
    p.add_argument("log")
    p.add_argument("-o", "--output", default="", help="PNG path (default: <log>/run.png)")
    p = sub.add_parser("replay", help="republish the log on its topics (needs rclpy)")
    p.add_argument("log")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (> 0)")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--clock", action="store_true", help="publish /clock from the log time")
    p.add_argument("--topics", nargs="*", default=None)
    p = sub.add_parser("verify", help="re-simulate from the logged commands and compare the states")
    p.add_argument("log")
    p.add_argument("--tolerance", type=float, default=1e-9, help="largest allowed pose difference (m)")
    p = sub.add_parser("score", help="skill metrics of the run (success, time, tip path, forces, contacts)")
    p.add_argument("log")
    p.add_argument("--target", default="", help="a branch name of the run's vessel (ICA, ECA, ...) or x,y,z in m")
    p.add_argument("--goal-radius", type=float, default=None, help="distance (m) that counts as reaching it")
    p.add_argument("--force-threshold", type=float, default=None, help="wall force (N) counted as at risk")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            print(log_info(args.log))
        elif args.command == "export" and args.format == "dataset":
            out = export_dataset(args.log, args.output, args.target or None, args.control_period,
                                 args.normalize_actions)
            print(f"wrote {out}")
        elif args.command == "export":
            for f in export_log(args.log, args.output, args.format):
                print(f"wrote {f}")
        elif args.command == "plot":
            out = args.output or str(Path(args.log) / "run.png")
            print(f"wrote {plot_log(args.log, out)}")
        elif args.command == "replay":
            if not args.rate > 0:
                raise ValueError(f"--rate: must be > 0 (got {args.rate})")
            print(f"published {replay_log(args.log, args.rate, args.loop, args.clock, args.topics)} messages")
        elif args.command == "verify":
            if not args.tolerance >= 0:
                raise ValueError(f"--tolerance: must be >= 0 m (got {args.tolerance})")
            res = verify_log(args.log, args.tolerance)
            status = "OK" if res["ok"] else "FAILED"
            print(f"verify {status}: {res['ticks']} ticks re-simulated; {res['message']}"
                  + ("" if res["complete"] else " (log incomplete: read up to its last flush)"))
            return 0 if res["ok"] else 1
        elif args.command == "score":
            m = score_log(args.log, args.target or None, args.goal_radius, args.force_threshold)
            print(m.as_json() if args.json else format_metrics(m))
    except ValueError as exc:
        print(f"catheter_log: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
