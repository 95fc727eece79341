"""tracenet export CHECKPOINT --out model.onnx: one verified, self-describing ONNX file (docs/export.md)."""
from tracenet.commands import finite_float

HELP = "export a checkpoint to one self-checked ONNX file for the robot (optionally int8)"
DESCRIPTION = (
    "Export the inference graph (attention logit maps + distance maps) with dynamic height and width, "
    "the runtime contract and provenance in its metadata, after checking it against torch and the "
    "sliding-window equivalence. Nothing reaches --out unless every check passes.")


def add_arguments(p):
    p.add_argument("checkpoint", help="training checkpoint (.pt)")
    p.add_argument("--out", required=True, help="destination ONNX file (written atomically)")
    p.add_argument("--input-size", default="314x628", metavar="HxW",
                   help="the frame size the runtime feeds, HEIGHTxWIDTH (default: %(default)s)")
    layout = p.add_mutually_exclusive_group()
    layout.add_argument("--nhwc-uint8", dest="nhwc_uint8", action="store_true", default=True,
                        help="input is the camera's uint8 HxWx3 frame; preprocessing in the graph (default)")
    layout.add_argument("--nchw-float", dest="nhwc_uint8", action="store_false",
                        help="input is the normalised float NCHW RGB tensor")
    p.add_argument("--color", choices=("BGR", "RGB"), default=None,
                   help="channel order of the uint8 input (default: BGR, OpenCV's; NCHW-float is RGB)")
    p.add_argument("--opset", type=int, default=18, help="ONNX opset, 17..20 (default: %(default)s)")
    p.add_argument("--int8", action="store_true", help="static QDQ int8 quantisation (u8s8, per channel)")
    p.add_argument("--calib", nargs="+", default=[], metavar="DRIVE", help="drive logs to calibrate on")
    p.add_argument("--calib-frames", type=int, default=64, help="calibration frames (default: %(default)s)")
    p.add_argument("--eval-drive", nargs="+", default=[], metavar="DRIVE",
                   help="drives with truth.jsonl to measure the int8 accuracy change on "
                        "(default: the calibration drives that have truth)")
    p.add_argument("--mirror-average", action="store_true",
                   help="also run the left-right mirror of each frame and average each class's max logit with its "
                        "mirror's (left and right swapped): about +1 point direction-level for twice the compute "
                        "(docs/export.md); default off")
    p.add_argument("--max-drop", type=finite_float, default=1.0,
                   help="refuse int8 when direction-level accuracy drops more points than this (default: %(default)s)")
    p.add_argument("--max-distance-increase", type=finite_float, default=0.5, metavar="M",
                   help="refuse int8 when the distance L1 grows by more metres than this (default: %(default)s)")


def run(args) -> int:
    from export.onnx_export import export_checkpoint, parse_size

    if args.calib_frames < 1:
        raise ValueError("--calib-frames must be at least 1")
    if args.max_distance_increase < 0:
        raise ValueError(f"--max-distance-increase must be 0 or more metres, got {args.max_distance_increase:g}")
    if (args.calib or args.eval_drive) and not args.int8:
        raise ValueError("--calib / --eval-drive only apply with --int8")
    export_checkpoint(args.checkpoint, args.out, parse_size(args.input_size), nhwc_uint8=args.nhwc_uint8,
                      color=args.color, opset=args.opset, int8=args.int8, calib=args.calib,
                      eval_drives=args.eval_drive, calib_frames=args.calib_frames, max_drop=args.max_drop,
                      mirror_average=args.mirror_average, max_distance_increase=args.max_distance_increase,
                      log=lambda line: print(line, flush=True))
    return 0
