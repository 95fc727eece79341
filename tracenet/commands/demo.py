"""tracenet demo --out runs/demo: world -> labels -> training -> export -> evaluation -> CAN bench -> report."""
from tracenet.commands import seed_int

HELP = "run the main job end to end on the synthetic campus and write a report"
DESCRIPTION = ("Build the synthetic campus, infer partial labels from the demonstration drives, train TraceNet "
               "(light backbone), export and verify the ONNX model, evaluate on a held-out demonstration drive "
               "(familiar) and the test route (unfamiliar), run the daemon against the simulated drive controller "
               "over a CAN bus, and write report.md. Resumable: finished stages are skipped until their command or "
               "their source changes; --fresh redoes all.")


def add_arguments(p):
    p.add_argument("--out", default="runs/demo", help="output folder (default: %(default)s)")
    p.add_argument("--small", action="store_true", help="a small world and a short training (about 5 minutes)")
    p.add_argument("--fresh", action="store_true", help="redo every stage")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the world, labels and training (default 0)")


def run(args) -> int:
    import time
    from pathlib import Path

    from tracenet.demo import plan, run_stages
    from tracenet.report import summary_lines, write_report

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    stages = run_stages(out, plan(out, args.small, args.seed), fresh=args.fresh)
    report = write_report(out, stages, small=args.small, wall_s=time.time() - t0)
    print()
    for line in summary_lines(out):
        print(line)
    print(f"report: {report}")
    return 0
