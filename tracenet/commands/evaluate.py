"""tracenet evaluate MODEL DRIVE... --out DIR: the paper's tables against truth.jsonl."""
from tracenet.commands import finite_float

HELP = "score a checkpoint or ONNX model on drives with truth (the paper's tables)"


def add_arguments(p):
    p.add_argument("model", help="checkpoint (.pt) or exported model (.onnx)")
    p.add_argument("drives", nargs="+", metavar="DRIVE", help="drive logs with truth.jsonl")
    p.add_argument("--out", default="runs/evaluate", help="output folder (default: %(default)s)")
    p.add_argument("--every", type=int, default=1, help="score every N-th frame")
    p.add_argument("--threshold", type=finite_float, default=None, help="existence threshold (default: the model's, 0.9)")
    p.add_argument("--threads", type=int, default=0,
                   help="torch / ONNX Runtime threads (default 0: torch's choice, 1 for ONNX Runtime)")
    p.add_argument("--temporal", action="store_true",
                   help="also score the runtime's k-of-n filter over the frames in order (what the robot acts "
                        "on); every frame is then inferred, every N-th scored")
    p.add_argument("--runtime-config", metavar="RUNTIME_TOML", default=None,
                   help="with --temporal: the [filter] (and a [model] threshold) of this runtime.toml "
                        "(default: the runtime's defaults)")
    p.add_argument("--mirror-average", action="store_true",
                   help="checkpoints only: score the net as `tracenet export --mirror-average` exports it "
                        "(each frame and its mirror, plus the plain pass that gives top-1: three times the "
                        "compute)")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from train.evaluate import evaluate, render_markdown

    if args.threshold is not None and not 0.0 < args.threshold < 1.0:
        raise ValueError(f"--threshold is a probability, in (0, 1), got {args.threshold:g} "
                         "(leave it out for the model's own)")
    if args.every < 1:
        raise ValueError("--every must be at least 1")
    if args.threads < 0:
        raise ValueError(f"--threads must be 0 (the default: torch's choice, 1 for ONNX Runtime) or more, "
                         f"got {args.threads}")
    temporal, threshold = None, args.threshold
    if args.runtime_config and not args.temporal:
        raise ValueError("--runtime-config gives --temporal its filter: add --temporal")
    if args.temporal:
        from runtime.config import FilterConfig, load_config

        temporal = FilterConfig()
        if args.runtime_config:
            rc = load_config(args.runtime_config)
            temporal = rc.filter
            if threshold is None and rc.model.threshold >= 0:   # as the daemon decodes
                threshold = rc.model.threshold
    results = evaluate(args.model, args.drives, args.out, every=args.every, threshold=threshold,
                       threads=args.threads, progress=not args.quiet, temporal=temporal,
                       mirror_average=args.mirror_average)
    print(render_markdown(results))
    print(f"tables and pictures: {args.out}")
    return 0
