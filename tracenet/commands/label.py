"""tracenet label DRIVES... --out DIR: partial affordance labels from the drives' own trajectories.

Angular speed (or curvature) per drive, spatial synchronisation of all drives by position and
heading, a sticky HDP-HMM segmentation of the synchronised statistic, states -> straight / left /
right, and each frame labelled from its drive's future poses within --max-distance (docs/labels.md).
"""
from tracenet.commands import finite_float, seed_int

HELP = "infer partial affordance labels from drives (sticky HDP-HMM segmentation)"
DESCRIPTION = __doc__.split("\n\n", 1)[1].strip()


def add_arguments(p):
    p.add_argument("drives", nargs="+", metavar="DRIVE", help="drive log folders (several runs of the route)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (labels-index.json, <name>/labels.jsonl, figures)")
    p.add_argument("--max-distance", type=finite_float, default=15.0, help="projection distance for labels, metres (default 15)")
    p.add_argument("--feature", choices=("angular_speed", "curvature"), default="angular_speed",
                   help="segmentation feature: angular speed dtheta/dt or curvature dtheta/ds (default angular_speed)")
    p.add_argument("--states", type=int, default=10, metavar="L", help="HDP-HMM truncation level (default 10)")
    p.add_argument("--seed", type=seed_int, default=0, help="sampler seed (default 0)")
    p.add_argument("--sweeps", type=int, default=200, help="Gibbs sweeps (default 200)")
    p.add_argument("--burn-in", type=int, default=None, help="sweeps before samples are kept (default: half)")
    p.add_argument("--kappa", type=finite_float, default=50.0, help="stickiness (default 50)")
    p.add_argument("--alpha", type=finite_float, default=1.0, help="transition concentration (default 1)")
    p.add_argument("--gamma", type=finite_float, default=1.0, help="top-level concentration (default 1)")
    p.add_argument("--resample-concentrations", action="store_true",
                   help="resample alpha+kappa, rho and gamma under vague priors")
    p.add_argument("--straight-below", type=finite_float, default=None,
                   help="states with |mean| below this are straight (default 0.05 rad/s, or 0.025 1/m for curvature)")
    p.add_argument("--window", type=finite_float, default=1.0, help="yaw differencing window, metres of travel (default 1)")
    p.add_argument("--min-turn-deg", type=finite_float, default=25.0,
                   help="turning runs that change the heading by less are straight (default 25)")
    p.add_argument("--path", choices=("consensus", "own"), default="consensus",
                   help="project the drive's future path as driven (own) or moved across onto the drives' "
                        "mean line (consensus, default)")
    p.add_argument("--no-cross-drive", action="store_true",
                   help="do not add the directions other drives took at the same place as extra labels "
                        "(train/labels/crossdrive.py)")
    p.add_argument("--cross-drive-radius", type=finite_float, default=1.5, metavar="M",
                   help="same place for the cross-drive extras: frames within this many metres (default 1.5)")
    p.add_argument("--absent-on-turn", choices=("none", "opposite", "all"), default="none",  # crossdrive.ON_TURN
                   help="known negatives on a frame's own turn: the other turning direction (opposite) or "
                        "every other direction (all); default none (docs/labels.md)")
    p.add_argument("--absent-straight-after-deg", type=finite_float, default=0.0, metavar="DEG",
                   help="with --absent-on-turn opposite: straight absent too once the heading has turned DEG "
                        "degrees since the frame's turn began (default 0: off)")
    p.add_argument("--absent-consensus", type=int, default=0, metavar="N",
                   help="known negatives where N drives (the frame's own included) passed and none took a "
                        "direction; assumes the drives cover every branch there (default 0: off)")
    p.add_argument("--absent-beyond-horizon", type=finite_float, default=0.0, metavar="M",
                   help="known negatives while the drive's own next turn starts 3 to M metres past "
                        "--max-distance (the truth does not list it yet); default 0: off")
    p.add_argument("--absent-beyond-classes", choices=("turn", "turns"), default="turn",  # crossdrive.BEYOND_CLASSES
                   help="with --absent-beyond-horizon: that turn's direction only (turn, default) or both "
                        "turning directions (turns)")
    p.add_argument("--absent-unseen-turn", action="store_true",
                   help="frames on their own turn whose turn is out of view (left unlabelled: 'turn not "
                        "visible') get straight and the other turn as known negatives, in <drive>/absences.jsonl")
    p.add_argument("--overlays", type=int, default=6, help="overlay frames to draw (default 6; 0: none)")
    p.add_argument("--no-figures", action="store_true", help="skip the top view and the overlays")
    p.add_argument("--quiet", action="store_true", help="print only warnings and the summary")


def run(args) -> int:
    from dataclasses import replace

    from train.labels.features import FeatureParams
    from train.labels.hdphmm import HMMConfig
    from train.labels.crossdrive import CrossDriveParams
    from train.labels.pipeline import LabelParams, label_drives

    if args.max_distance <= 0:
        raise ValueError(f"--max-distance must be positive, got {args.max_distance}")
    import os

    seen = {}
    for d in args.drives:  # one drive twice would count as two agreeing drives in the cross-drive vote
        key = os.path.realpath(d)
        if key in seen:
            raise ValueError(f"{d}: the same drive as {seen[key]}, given twice")
        seen[key] = d
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"--out {args.out}: is a file; the labels go into a folder")
    if args.states < 1:
        raise ValueError(f"--states must be at least 1, got {args.states}")
    if args.sweeps < 2:
        raise ValueError(f"--sweeps must be at least 2, got {args.sweeps}")
    burn = args.sweeps // 2 if args.burn_in is None else args.burn_in
    if not 0 <= burn < args.sweeps:
        raise ValueError(f"--burn-in must be in [0, --sweeps), got {burn}")
    if args.cross_drive_radius <= 0:
        raise ValueError(f"--cross-drive-radius must be positive, got {args.cross_drive_radius}")
    if args.window <= 0:
        raise ValueError(f"--window must be positive (metres of travel), got {args.window}")
    if args.straight_below is not None and args.straight_below <= 0:
        raise ValueError(f"--straight-below must be positive, got {args.straight_below}")
    if args.min_turn_deg < 0:
        raise ValueError(f"--min-turn-deg must be 0 or more, got {args.min_turn_deg}")
    if args.overlays < 0:
        raise ValueError(f"--overlays must be 0 (none) or more, got {args.overlays}")
    if args.absent_consensus == 1 or args.absent_consensus < 0:
        raise ValueError(f"--absent-consensus must be 0 (off) or at least 2 drives, got {args.absent_consensus}")
    if args.absent_straight_after_deg and (not 0 < args.absent_straight_after_deg < 180
                                           or args.absent_on_turn != "opposite"):
        raise ValueError(f"--absent-straight-after-deg needs --absent-on-turn opposite and an angle in (0, 180) degrees, "
                         f"got {args.absent_straight_after_deg} with --absent-on-turn {args.absent_on_turn}")
    if args.absent_beyond_horizon < 0:
        raise ValueError(f"--absent-beyond-horizon must be 0 (off) or positive, got {args.absent_beyond_horizon}")
    if (args.absent_on_turn != "none" or args.absent_consensus or args.absent_beyond_horizon) and args.no_cross_drive:
        raise ValueError("--absent-on-turn / --absent-consensus / --absent-beyond-horizon need the cross-drive "
                         "matching: drop --no-cross-drive")
    params = LabelParams(
        max_distance=args.max_distance,
        features=replace(FeatureParams(), feature=args.feature, window_m=args.window),
        hmm=replace(HMMConfig(), L=args.states, sweeps=args.sweeps, burn_in=burn, kappa=args.kappa,
                    alpha=args.alpha, gamma=args.gamma, resample_concentrations=args.resample_concentrations),
        straight_below=args.straight_below, min_turn_deg=args.min_turn_deg, path=args.path, seed=args.seed,
        cross_drive=CrossDriveParams(enabled=not args.no_cross_drive, radius_m=args.cross_drive_radius,
                                     on_turn=args.absent_on_turn,
                                     straight_after_deg=args.absent_straight_after_deg,
                                     consensus_min_drives=args.absent_consensus,
                                     beyond_horizon_m=args.absent_beyond_horizon,
                                     beyond_classes=args.absent_beyond_classes,
                                     unseen_turn=args.absent_unseen_turn))

    def log(msg):
        if not args.quiet or msg.startswith("warning"):
            print(msg, flush=True)

    report = label_drives(args.drives, args.out, params, log=log, figures=not args.no_figures,
                          overlays=args.overlays)
    if args.quiet and "quality" in report:
        from train.labels.quality import format_summary

        print("\n".join(format_summary(report["quality"])))
    print(f"labelled {report['labelled']}/{report['frames']} frames of {len(report['drives'])} drive(s) -> {args.out}")
    return 0
