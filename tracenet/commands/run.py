"""tracenet run: the on-robot daemon (camera -> ONNX Runtime -> CAN), as systemd starts it."""
from tracenet.commands import check_output_file, finite_float

HELP = "run the on-robot daemon: camera frames in, CAN commands out"
DESCRIPTION = ("Run the TraceNet runtime daemon with a TOML configuration (docs/runtime.md). "
               "Stops on SIGTERM/SIGINT (the last command sent is a stop), at the end of a file source, "
               "or after --max-frames / --duration.")


def add_arguments(p):
    p.add_argument("--config", default="/etc/tracenet/runtime.toml", help="runtime.toml (default: %(default)s)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many processed frames (tests)")
    p.add_argument("--duration", type=finite_float, default=None, help="stop after this many seconds")
    p.add_argument("--stats", default=None, help="write the run's counters and latencies (JSON) here at exit")
    p.add_argument("--check", action="store_true",
                   help="only validate the configuration and load the model, then exit (0 = good)")


def _warn_unreachable(cfg) -> None:
    """Paths the systemd unit's sandbox hides from the service or makes read-only: the config is
    valid, but `systemctl start` would fail on them (or lose what it writes)."""
    import sys

    from tracenet.service_sandbox import unit_sandbox, unreachable

    unit, sb = unit_sandbox()
    reads = {"model.path": cfg.model.path, "camera.source": cfg.camera.source,
             "camera.calibration": cfg.camera.calibration}
    writes = {"debug.snapshot_dir": cfg.debug.snapshot_dir, "debug.stats_path": cfg.debug.stats_path,
              "debug.candump_log": cfg.debug.candump_log, "debug.frame_log": cfg.debug.frame_log}
    for line in unreachable(reads, writes, sb):
        print(f"warning: {line}, under {unit}", file=sys.stderr)
    channel, interface = cfg.can.bus.get("channel"), cfg.can.bus.get("interface", "socketcan")
    if sb.can_devices and interface == "socketcan" and isinstance(channel, str) and channel not in sb.can_devices:
        print(f"warning: [can] channel = \"{channel}\", but {unit} waits for {', '.join(sb.can_devices)} (each start "
              f"waits 90 s for it): install-service --can-interface {channel}", file=sys.stderr)


def run(args) -> int:
    from dataclasses import replace

    from runtime.config import load_config

    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration:g}")
    check_output_file("--stats", args.stats, makes_folder=True)  # atomic_write_text makes the folder
    cfg = load_config(args.config)
    if args.stats:
        cfg = replace(cfg, debug=replace(cfg.debug, stats_path=args.stats))
    if args.check:
        from runtime.inference import ModelSession

        m = cfg.model
        s = ModelSession(m.path, m.threads, m.providers, m.sha256, None, m.warmup_runs)
        if cfg.camera.calibration:  # the daemon reads it at start, after the model: refuse it here too
            from runtime.drivelog import read_camera

            read_camera(cfg.camera.calibration)
        from runtime.sources import check_drive_rate

        check_drive_rate(cfg.camera)  # as the daemon does at start
        _warn_unreachable(cfg)
        print(f"{args.config}: configuration valid; model {m.path} loads ({s.width}x{s.height} "
              f"{s.layout.input.layout}, classes {', '.join(s.layout.classes)})")
        return 0
    from runtime.daemon import Daemon

    return Daemon(cfg, max_frames=args.max_frames, duration_s=args.duration).run()
