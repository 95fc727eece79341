"""tracenet check DRIVE...: validate drive logs and print a summary of each."""
HELP = "validate drive logs and print a summary per drive"


def add_arguments(p):
    p.add_argument("drives", nargs="+", metavar="DRIVE", help="drive log folders")
    p.add_argument("--quick", action="store_true", help="do not decode every image")


def run(args) -> int:
    from runtime.drivelog import read_drive, summarize

    print(f"{'drive':40s} {'frames':>7s} {'posed':>6s} {'duration':>9s} {'distance':>9s} {'fps':>6s} {'pose Hz':>8s} truth")
    for d in args.drives:
        s = summarize(read_drive(d, check_images=not args.quick))
        print(f"{s['drive'][-40:]:40s} {s['frames']:7d} {s['frames_with_pose']:6d} {s['duration_s']:8.1f}s {s['distance_m']:8.1f}m "
              f"{s['frame_rate_hz']:6.1f} {s['pose_rate_hz']:8.1f} {'yes' if s['truth'] else 'no'}")
        if s["frames_with_pose"] < s["frames"]:  # labels and training need a pose per frame
            print(f"warning: {s['drive']}: {s['frames'] - s['frames_with_pose']} of {s['frames']} frames lie outside "
                  "the poses' time span (no pose to label them with)")
    return 0
