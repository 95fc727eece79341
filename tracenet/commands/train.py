"""tracenet train LABELS --out DIR: TraceNet from partial labels (see train/trainer.py)."""
from tracenet.commands import finite_float, seed_int

HELP = "train TraceNet on partial labels from `tracenet label`"
DESCRIPTION = ("Train TraceNet on the partial labels written by `tracenet label`. Runs on CPU cores, or on several "
               "processes under torchrun (DistributedDataParallel). Writes last.pt (every epoch, atomically), "
               "metrics.csv and learning-curves.png to --out.")


def add_arguments(p):
    p.add_argument("labels", help="labels-index.json written by `tracenet label` (or its folder)")
    p.add_argument("--out", default="runs/train", help="output folder (default: %(default)s)")
    p.add_argument("--backbone", default="mobilenetv2", help="vgg16 | mobilenetv2 | efficientnet_lite0")
    p.add_argument("--width", type=finite_float, default=1.0, help="width multiplier of the light backbones")
    p.add_argument("--pretrained", default=None,
                   help="'imagenet' (weights shipped in an installed package) or a local state-dict file")
    p.add_argument("--trunk-blocks", type=int, default=0,
                   help="efficientnet_lite0: keep the first N of its 11 MBConv blocks (10: 0.90 GMAC; 0: all)")
    p.add_argument("--photometric-norm", default="none", metavar="MODE",
                   help="none | standardise | grey_world: per-frame colour statistics normalisation in the model's preprocessing (exported "
                        "inside the graph): standardise = each channel to the training mean / std")
    p.add_argument("--global-context", action="store_true",
                   help="add a per-image bias from the mean of all cells to every attention map (heads.ContextHead); "
                        "default off: the paper's heads, each cell on its own receptive field")
    p.add_argument("--row-position", action="store_true",
                   help="the attention head also sees each cell's height above the frame's bottom edge "
                        "(with a fixed camera over flat ground, a distance; heads.AttentionHead); default "
                        "off: the paper's head")
    p.add_argument("--view-size", type=int, default=224, metavar="PX",
                   help="side of a training view, a multiple of 16 (default 224, the paper's); the distance "
                        "head spans one view, so the exported file reads distances for views of this size")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--steps", type=int, default=100, help="steps per epoch")
    p.add_argument("--batch", type=int, default=32,
                   help="views per step and process (0 with --full-frames N: whole frames only)")
    p.add_argument("--lr", type=finite_float, default=1e-3)
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--views", default="SPN", help="view kinds for the ablations: any of S, P, N")
    p.add_argument("--branches", default="T+M+D", help="T, T+M or T+M+D")
    p.add_argument("--augment", default="light", help="none | light | strong")
    p.add_argument("--zone-negatives", action="store_true",
                   help="S / P views: the cells outside the safe zone are negative for the assigned class")
    p.add_argument("--centre-loss", default="none", metavar="CLASSES",
                   help="turns | all: S / P views of these classes get a spatial softmax over the assigned "
                        "class's map, pulled to the labelled attention centre, so the decoder's argmax lands "
                        "there (default none: the paper's losses)")
    p.add_argument("--centre-weight", type=finite_float, default=1.0, metavar="W",
                   help="the centre loss's share against the others (after the magnitude balancing; default 1)")
    p.add_argument("--centre-head-only", action="store_true",
                   help="the centre loss trains the attention head only: its gradient stops at the backbone's "
                        "features, which the other losses alone shape")
    p.add_argument("--centre-head", action="store_true",
                   help="with --centre-loss: a second set of maps, on detached features, learns where the "
                        "centre is; the existence maps keep the paper's losses alone, and the exported maps "
                        "take their max from those and their argmax from these (docs/model.md)")
    p.add_argument("--centre-head-grad", action="store_true",
                   help="with --centre-head: its loss trains the backbone too (default: the centre head "
                        "reads detached features, so the existence training is the plain one)")
    p.add_argument("--oracle-truth", action="store_true",
                   help="upper bound for comparisons: fill the unknown classes from the drives' truth.jsonl "
                        "(whole frames of --full-frames: the frame's truth; with --batch 0, every frame of "
                        "the training drives, labelled or not: the fully supervised whole-frame upper bound)")
    p.add_argument("--pu-prior", type=finite_float, default=0.0,
                   help="> 0: treat unknown classes as positive-unlabelled with this prior (nnPU); 0: the paper's loss")
    p.add_argument("--ml-pos-weight", type=finite_float, default=1.0, metavar="W",
                   help="weight of the multi-label positives against the negatives (default 1: the paper's "
                        "loss); > 1 restores recall at the 0.9 threshold when labels carry absent directions")
    p.add_argument("--extra-anchor", type=finite_float, default=0.0, metavar="P",
                   help="probability that a frame with directions from other drives has its view cut around "
                        "one of them, as that drive's own frame would be (default 0: the frame's own direction)")
    p.add_argument("--absence-views", type=finite_float, default=0.0, metavar="P",
                   help="probability that a view is cut from a frame with absences only (labels from "
                        "tracenet label --absent-unseen-turn), anywhere in it (not with --batch 0 or "
                        "--oracle-truth); default 0: none")
    p.add_argument("--full-frames", type=int, default=0, metavar="N",
                   help="also N whole frames per step, trained on their frame-level directions (the "
                        "decoder's max over the full image); default 0: views only, as the paper")
    p.add_argument("--teacher", metavar="MODEL.onnx", default="",
                   help="whole frames of --full-frames come from every frame of the training drives, and "
                        "this exported net's full-image probabilities fill what the labels leave unknown "
                        "(train/teacher.py); the labels' own, other drives' and absent directions win")
    p.add_argument("--teacher-band", type=finite_float, nargs=2, default=(0.1, 0.9), metavar=("LO", "HI"),
                   help="teacher probability <= LO: negative, >= HI: positive, between: unknown (default 0.1 0.9)")
    p.add_argument("--init", metavar="CHECKPOINT", default="",
                   help="start from this checkpoint's weights and model (fresh optimiser and schedule; "
                        "the model flags are then those of the checkpoint)")
    p.add_argument("--straight-keep", type=finite_float, default=1 / 6, help="fraction of straight frames kept")
    p.add_argument("--no-balance", action="store_true", help="sample frames uniformly, not class-balanced")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's choice)")
    p.add_argument("--freeze-blocks", type=int, default=0,
                   help="keep the first N backbone blocks fixed (pretrained features; cheaper steps)")
    p.add_argument("--ema", type=finite_float, default=0.0, metavar="DECAY",
                   help="ship a moving average of the weights with this decay per step, e.g. 0.99 "
                        "(train/ema.py; default 0: the last step's weights)")
    p.add_argument("--hold-out", action="append", default=[], metavar="DRIVE_NAME",
                   help="leave this drive's labels out of training (repeatable)")
    p.add_argument("--resume", action="store_true", help="continue from --out/last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run --out holds (without it, or --resume, a folder holding last.pt is refused)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from pathlib import Path

    from train.trainer import CENTRE_LOSS_CLASSES, TrainConfig, train

    from train.model.config import PHOTOMETRIC_MODES, TraceNetConfig

    if args.photometric_norm not in PHOTOMETRIC_MODES:
        raise ValueError(f"--photometric-norm '{args.photometric_norm}': use {', '.join(PHOTOMETRIC_MODES)}")
    if not set(args.views) <= set("SPN") or not args.views:
        raise ValueError(f"--views '{args.views}': use letters from S, P, N")
    for name in ("epochs", "steps"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if not args.lr > 0:
        raise ValueError(f"--lr must be positive, got {args.lr}")
    if not args.ml_pos_weight > 0:
        raise ValueError(f"--ml-pos-weight must be positive, got {args.ml_pos_weight}")
    if args.centre_loss not in CENTRE_LOSS_CLASSES:
        raise ValueError(f"--centre-loss '{args.centre_loss}': use {', '.join(CENTRE_LOSS_CLASSES)}")
    if not args.centre_weight > 0:
        raise ValueError(f"--centre-weight must be positive, got {args.centre_weight}")
    if args.centre_head_only and args.centre_loss == "none":
        raise ValueError("--centre-head-only needs --centre-loss turns or all")
    if args.centre_head and (args.centre_loss == "none" or args.centre_head_only):
        raise ValueError("--centre-head needs --centre-loss turns or all (its only loss), and not "
                         "--centre-head-only (which puts that loss on the attention head)")
    if args.centre_head_grad and not args.centre_head:
        raise ValueError("--centre-head-grad needs --centre-head")
    if not 0.0 <= args.absence_views < 1.0:
        raise ValueError(f"--absence-views must be in [0, 1), got {args.absence_views}")
    if not 0.0 <= args.extra_anchor <= 1.0:
        raise ValueError(f"--extra-anchor must be in [0, 1], got {args.extra_anchor}")
    zone_h, zone_w = TraceNetConfig.safe_zone_hw
    if args.view_size % 16 or args.view_size <= max(zone_h, zone_w):
        raise ValueError(f"--view-size must be a multiple of 16 larger than the {zone_h}x{zone_w} safe zone, "
                         f"got {args.view_size}")
    if args.full_frames < 0:
        raise ValueError(f"--full-frames must be >= 0, got {args.full_frames}")
    if args.batch < 0 or (args.batch == 0 and args.full_frames == 0):
        raise ValueError(f"--batch must be >= 1, or 0 with --full-frames N (whole frames only), got {args.batch}")
    if args.teacher and not Path(args.teacher).is_file():
        raise FileNotFoundError(f"--teacher {args.teacher}: no such file")
    lo, hi = args.teacher_band
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"--teacher-band {lo} {hi}: need 0 <= LO < HI <= 1")
    if args.ema and not 0.0 < args.ema < 1.0:
        raise ValueError(f"--ema must be in (0, 1) (or 0: off), got {args.ema}")
    if not 0.0 <= args.straight_keep <= 1.0:
        raise ValueError(f"--straight-keep is a fraction of the straight frames, in [0, 1], got {args.straight_keep}")
    if args.threads < 0:
        raise ValueError(f"--threads must be 0 (torch's choice) or more, got {args.threads}")
    if args.freeze_blocks < 0:
        raise ValueError(f"--freeze-blocks must be 0 or more, got {args.freeze_blocks}")
    labels = Path(args.labels)  # the options first: a mistake is found before any file is read
    if labels.is_dir():
        labels = labels / "labels-index.json"
    if not labels.is_file():
        raise FileNotFoundError(f"{labels}: no labels index (run `tracenet label` first)")
    pretrained = None if args.pretrained in (None, "none") else args.pretrained
    model = {"backbone": args.backbone, "width_mult": args.width, "pretrained": pretrained,
             "trunk_blocks": args.trunk_blocks, "photometric_norm": args.photometric_norm,
             "global_context": args.global_context, "view_size": args.view_size,
             "row_position": args.row_position, "centre_head": args.centre_head}
    cfg = TrainConfig(labels=str(labels), out=args.out, epochs=args.epochs, steps_per_epoch=args.steps,
                      batch_size=args.batch, lr=args.lr, seed=args.seed, straight_keep=args.straight_keep,
                      class_balanced=not args.no_balance, views=args.views, branches=args.branches,
                      augment=args.augment, threads=args.threads, hold_out=tuple(args.hold_out),
                      freeze_blocks=args.freeze_blocks, pu_prior=args.pu_prior,
                      ml_pos_weight=args.ml_pos_weight, full_frames=args.full_frames,
                      extra_anchor=args.extra_anchor, absence_views=args.absence_views,
                      zone_negatives=args.zone_negatives, centre_loss=args.centre_loss,
                      centre_weight=args.centre_weight, centre_head_only=args.centre_head_only,
                      centre_head_grad=args.centre_head_grad, ema_decay=args.ema,
                      oracle=args.oracle_truth, model=model, teacher=args.teacher,
                      teacher_band=tuple(args.teacher_band), init=args.init)
    cfg.branch_names()
    last = train(cfg, resume=args.resume, progress=not args.quiet, overwrite=args.overwrite)
    print(f"checkpoint: {last}")
    return 0
