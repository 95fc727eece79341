"""tracenet evaluate MODEL DRIVE... --out DIR: the paper's tables against truth.jsonl."""
from tracenet.commands import finite_float

HELP = "score a checkpoint or ONNX model on drives with truth (the paper's tables)"


def add_arguments(p):
    p.add_argument("model", help="checkpoint (.pt) or exported model (.onnx)")
    p.add_argument("drives", nargs="+", metavar="DRIVE", help="drive logs with truth.jsonl")
    p.add_argument("--out", default="runs/evaluate", help="output folder (default: %(default)s)")
    p.add_argument("--every", type=int, default=1, help="score every N-th frame")
    p.add_argument("--threshold", type=finite_float, default=None, help="existence threshold (default: the model's, 0.9)")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from train.evaluate import evaluate, render_markdown

    if args.every < 1:
        raise ValueError("--every must be at least 1")
    results = evaluate(args.model, args.drives, args.out, every=args.every, threshold=args.threshold,
                       threads=args.threads, progress=not args.quiet)
    print(render_markdown(results))
    print(f"tables and pictures: {args.out}")
    return 0
