"""``hil replay LOG``: a bus log back into the rig's dashboard, or onto a bus; ``hil controller --replay``.

``hil replay LOG`` decodes every frame of the log (any format :mod:`hil.wire.buslog` reads) and
writes a Rerun recording with the live controller's entity paths and blueprint, on the log's own
timeline (:func:`hil.replay.replay_to_rerun`). With a bus (``-i socketcan -c vcan0``) it plays the
log onto that bus with its original timing instead, ``--speed`` times faster, as ``can.player``
does. ``hil controller --replay LOG`` (:func:`run_controller_replay`) runs the controller offline on
the log's feedback and compares its commands with the log's.

A log that stops being readable part-way (truncated, corrupted) is replayed up to there; the
command then ends with its one-line error and exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.cli.common import add_decoder_arguments, fail, make_run_dir, write_json
from hil.node_cli import SetupError

if TYPE_CHECKING:
    from hil.cli.common import RigSetup
    from hil.control.laws import ControlLaw
    from hil.runtime.health import HealthSettings


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value:g}")
    return value


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="a bus log (.log .asc .blf .trc .csv .mf4) into the dashboard, or played onto a bus",
        description="Decode a bus log with the DBC (E2E checked, every cause counted) into a Rerun recording "
        "with the live run's entity paths and blueprint on the log's own timeline; with -i/-c, play it onto "
        "that bus with its original timing instead.",
    )
    parser.add_argument("log", type=Path, metavar="LOG", help="the bus log (format by suffix)")
    parser.add_argument("--period", type=float, default=1e-3, help="the run's control period [s] (default 1e-3)")
    parser.add_argument(
        "--speed", type=_speed, default=1.0, help="playing onto a bus: this many times the original pace"
    )
    parser.add_argument(
        "--sender",
        default=None,
        metavar="NODE",
        help="playing onto a bus: only the frames this DBC node sends (e.g. ACT: the actuators for a live controller)",
    )
    add_decoder_arguments(parser, "the replay's summary")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.replay import read_log
    from hil.wire.buslog import BusLogError
    from hil.wire.codec import FrameCodec

    try:
        codec = FrameCodec(args.dbc)
        log = read_log(args.log)
    except (BusLogError, OSError, ValueError) as exc:
        return fail("hil replay", exc)
    if getattr(args, "interface", None) or getattr(args, "channel", None):
        return _play(args, log, codec)
    from hil.replay import replay_to_rerun
    from hil.telemetry import new_recording_id

    run_dir = make_run_dir(args, f"replay-{args.log.stem}")
    summary = replay_to_rerun(
        log,
        args.rerun,
        control_period_s=args.period,
        codec=codec,
        recording_id=args.recording_id or new_recording_id(),
        default_save_path=run_dir / "replay.rrd",
    )
    print(summary.format(), flush=True)
    if args.summary_json:
        write_json(
            args.summary_json,
            {
                "frames": summary.frames,
                "ticks": summary.ticks,
                "span_s": summary.span_s,
                "by_cause": summary.by_cause,
                "by_message": summary.by_message,
                "health_events": [e.format() for e in summary.health_events],
                "recording": [str(p) for p in summary.recording],
                "error": str(summary.error) if summary.error else None,
            },
        )
    if log.error is not None:
        print(f"hil replay: {log.error}", file=sys.stderr)
        return 1
    return 0


def _play(args: argparse.Namespace, log: Any, codec: Any) -> int:
    import threading

    from hil.cli.monitor import install_stop_signals
    from hil.replay import play
    from hil.wire.bus import BusUnavailableError, open_bus

    frames = log.frames
    if args.sender is not None:
        ids = {s.frame_id for s in codec.specs.values() if args.sender in s.senders}
        if not ids:
            nodes = sorted({n for s in codec.specs.values() for n in s.senders})
            return fail("hil replay", SetupError(f"--sender {args.sender!r}: no such DBC node (nodes: {nodes})"))
        frames = [m for m in frames if m.arbitration_id in ids]
    try:
        bus = open_bus(args)
    except BusUnavailableError as exc:
        return fail("hil replay", exc)
    stop = threading.Event()
    restore = install_stop_signals(stop)
    print(
        f"hil replay: playing {len(frames)} frames of {args.log} onto {bus.channel_info} at {args.speed:g}x",
        flush=True,
    )
    try:
        summary = play(frames, bus, speed=args.speed, stop=stop.is_set)
    finally:
        restore()
        bus.shutdown()
    print(
        f"hil replay: sent {summary.sent} frames ({summary.failed} refused by the bus) spanning {summary.span_s:.3f} s "
        f"of the log in {summary.wall_s:.3f} s",
        flush=True,
    )
    if log.error is not None:
        print(f"hil replay: {log.error}", file=sys.stderr)
        return 1
    return 0


def run_controller_replay(args: argparse.Namespace, setup: RigSetup, law: ControlLaw, health: HealthSettings) -> int:
    """``hil controller --replay LOG``: the controller offline on the log's feedback (judged with ``health``),
    its commands compared with the log's."""
    from hil.node_cli import bus_log_path
    from hil.replay import read_log, replay_controller
    from hil.wire.buslog import BusLogError

    run_dir = make_run_dir(args, f"{setup.scenario.name}-controller-replay")
    try:
        log = read_log(args.replay)
        commands_path = bus_log_path(args, run_dir, "replay-commands.log")
    except (BusLogError, SetupError) as exc:
        return fail("hil controller", exc)
    print(
        f"hil controller: replaying {args.replay} ({len(log.frames)} frames) offline, scenario "
        f"{setup.scenario.name}, law {setup.law_name}, {1 / setup.control_period_s:g} Hz",
        flush=True,
    )
    comparison = replay_controller(
        log,
        law,
        setup.scenario.params,
        setup.reference,
        control_period_s=setup.control_period_s,
        health=health,
        commands_path=commands_path,
    )
    print(comparison.format(), flush=True)
    if args.summary_json:
        write_json(
            args.summary_json,
            {
                "ticks": comparison.ticks,
                "differing_ticks": [t for t, _ in comparison.differing],
                "max_abs_diff_A": comparison.max_abs_diff_A.tolist(),
                "resolution_A": comparison.resolution_A,
                "unmatched": comparison.unmatched,
                "commands": str(comparison.commands_path) if comparison.commands_path else None,
                "error": str(log.error) if log.error else None,
            },
        )
    if log.error is not None:
        print(f"hil controller: {log.error}", file=sys.stderr)
        return 1
    return 0
