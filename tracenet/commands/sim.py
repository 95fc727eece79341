"""tracenet sim --out DIR: generate the synthetic campus (drive logs with complete truth)."""
from tracenet.commands import seed_int

HELP = "generate the synthetic campus: demonstration drives, a test drive, truth and world.json"
DESCRIPTION = (
    "Generate a procedural campus and drive it: DIR/demo_00..demo_{N-1} (the demonstration route "
    "driven N times), DIR/test_00 (unseen roads plus parts of the demonstration route in reverse, "
    "in other light), each a drive log with truth.jsonl and meta.yaml, and DIR/world.json (the road "
    "graph). The same seed gives identical drive logs.")


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--seed", type=seed_int, default=0, help="world and runs seed (default 0)")
    p.add_argument("--demo-drives", type=int, default=None, metavar="N",
                   help="demonstration drives (default 5, or 2 with --small)")
    p.add_argument("--small", action="store_true", help="a tiny world for tests and demos (seconds)")
    p.add_argument("--vary-lighting", action="store_true",
                   help="vary time of day and weather between the demonstration drives")
    p.add_argument("--test-lighting", default="dusk",
                   help="lighting of the test drive (day, morning, overcast, wet, evening, dusk)")
    p.add_argument("--alt-routes", type=int, default=0, metavar="N",
                   help="N more demonstration drives (alt_00..), each on another route through the demo route's "
                        "junctions that takes other branches there and keeps off the test route's roads")
    p.add_argument("--only", nargs="+", metavar="DRIVE",
                   help="write only these drives (e.g. alt_00 alt_01); the others are planned, not rendered")
    p.add_argument("--workers", type=int, default=2, help="drives rendered in parallel (default 2)")


def run(args) -> int:
    from train.sim.appearance import PRESETS
    from train.sim.campus import generate

    if args.test_lighting not in PRESETS:
        raise ValueError(f"--test-lighting: unknown lighting '{args.test_lighting}' "
                         f"(choose from {', '.join(PRESETS)})")
    if args.demo_drives is not None and args.demo_drives < 1:
        raise ValueError("--demo-drives must be at least 1")
    if args.alt_routes < 0:
        raise ValueError("--alt-routes must be 0 or more")
    if args.workers < 1:
        raise ValueError("--workers must be at least 1")
    generate(args.out, seed=args.seed, small=args.small, demo_drives=args.demo_drives,
             vary_lighting=args.vary_lighting, test_lighting=args.test_lighting, workers=args.workers,
             progress=lambda m: print(m, flush=True), only=args.only, alt_routes=args.alt_routes)
    return 0
