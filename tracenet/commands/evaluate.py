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
    p.add_argument("--temporal", nargs="?", const="", default=None, metavar="RUNTIME_TOML",
                   help="also score the runtime's k-of-n filter over the frames in order (what the robot acts "
                        "on), with the [filter] of this runtime.toml, or its defaults when none is named; every "
                        "frame is then inferred, every N-th scored")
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
    temporal = None
    if args.temporal is not None:
        from runtime.config import FilterConfig, load_config

        temporal = load_config(args.temporal).filter if args.temporal else FilterConfig()
    results = evaluate(args.model, args.drives, args.out, every=args.every, threshold=args.threshold,
                       threads=args.threads, progress=not args.quiet, temporal=temporal)
    print(render_markdown(results))
    print(f"tables and pictures: {args.out}")
    return 0
