"""`tracenet train`: TraceNet from partial labels, on CPU cores or under torchrun.

Recipe (CPU-sized version of the paper's): batches of class-balanced views (S / P / N in equal
proportions), AdamW with warm-up and cosine decay, loss weights from the running magnitudes.
An epoch is a fixed number of steps; after every epoch the checkpoint `last.pt` is written
atomically (weights, optimiser, loss balancer, options, a digest of the labels), so `--resume`
after a kill loses at most one epoch; each epoch draws from its own generator (seed, rank,
epoch), so a resumed run continues the same random stream with no RNG state saved.

Distributed: under `torchrun --nproc-per-node N`, each process draws its own views (seed +
rank) and DistributedDataParallel averages the gradients (gloo on CPU, NCCL on GPUs); rank 0
writes checkpoints and logs.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from runtime.errors import TraceNetError
from runtime.files import atomic_path, atomic_write_text, folder_lock, remove_stale_temps
from train.checkpoint import read_payload, save_checkpoint, unwrap
from train.dataset import (FrameStore, ViewSampler, absences_from_labels, examples_from_labels, teacher_examples,
                           truth_examples)
from train.ema import WeightAverage
from train.labels.labelset import check_against_drives
from train.losses import TraceNetLoss
from train.model.config import CLASSES, TraceNetConfig
from train.model.tracenet import build_model
from train.views import downsample_straight


@dataclass
class TrainConfig:
    labels: str = ""                 # labels-index.json from `tracenet label`
    out: str = "runs/train"
    epochs: int = 10
    steps_per_epoch: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    seed: int = 0
    straight_keep: float = 1 / 6     # the paper kept about one sixth of the straight frames
    class_balanced: bool = True
    views: str = "SPN"               # ablation: which view kinds (S / P / N)
    branches: str = "T+M+D"          # ablation: T / T+M / T+M+D
    zone_negatives: bool = False     # S / P views: cells outside the safe zone negative for the class
    zone_margin: float = 16.0        # ... pixels the zone grows by before that (edge cells stay unknown)
    centre_loss: str = "none"        # S / P views of these classes (none / turns / all): the assigned
                                     # class's map peaks at the labelled centre (losses.centre_loss)
    centre_weight: float = 1.0       # ... its balanced weight times this
    centre_head_only: bool = False   # ... and it trains the attention head only, not the backbone
    centre_head_grad: bool = False   # with the model's centre head: its loss trains the backbone too
    oracle: bool = False             # upper bound only: unknown ml entries filled from truth.jsonl
    teacher: str = ""                # whole frames: this exported net fills what the labels leave unknown (train/teacher.py)
    teacher_band: tuple = (0.1, 0.9) # ... its probability <= lo -> -1, >= hi -> +1, between unknown
    init: str = ""                   # start from this checkpoint's weights and model args (fresh optimiser, schedule)
    pu_prior: float = 0.0            # > 0: nnPU risk on the unknown multi-label entries (losses.pu_risk)
    ml_pos_weight: float = 1.0       # multi-label positives weigh this much (losses.multilabel_loss)
    extra_anchor: float = 0.0        # probability a frame with extras has its view cut around one (ViewSampler)
    absence_views: float = 0.0       # probability a view comes from an absences-only frame (absences.jsonl)
    full_frames: int = 0             # whole frames per step beside the views, multi-label only (full_batch);
                                     # with batch_size 0 the only input (whole frames only)
    augment: str = "light"           # train.augment preset: none / light / strong
    val_fraction: float = 0.1        # labelled frames held out (by contiguous blocks) for validation
    threads: int = 0                 # torch intra-op threads (0: leave torch's default)
    freeze_blocks: int = 0           # backbone blocks (from the input side) kept fixed: cheaper steps
    ema_decay: float = 0.0           # > 0: the checkpoint holds this moving average of the weights (train/ema.py)
    hold_out: tuple = ()             # drive names whose labels are left out (the familiar test drive)
    model: dict = field(default_factory=dict)  # TraceNetConfig fields
    _stop_after_epochs: int = 0      # tests: stop early as if killed (the schedule stays `epochs` long)

    def branch_names(self):
        names = {"T": "top1", "M": "ml", "D": "distance"}
        parts = self.branches.split("+")
        if not parts or any(p not in names for p in parts):
            raise ValueError(f"branches '{self.branches}': use T, T+M or T+M+D")
        return tuple(names[p] for p in parts)


CENTRE_LOSS_CLASSES = {"none": (), "turns": tuple(i for i, c in enumerate(CLASSES) if c != "straight"),
                       "all": tuple(range(len(CLASSES)))}


def centre_classes(name: str) -> tuple:
    """TrainConfig.centre_loss -> the class indices whose views carry a centre target.  "turns"
    leaves out straight, whose centre is the point 15 m down the road, at much the same place in
    every frame (measured: straight's false positives rose as much either way, docs/benchmarks.md)."""
    if name not in CENTRE_LOSS_CLASSES:
        raise ValueError(f"centre_loss '{name}': use {', '.join(CENTRE_LOSS_CLASSES)}")
    return CENTRE_LOSS_CLASSES[name]


# TrainConfig fields a resumed run may change: where it writes, how many threads, the test switch
RESUME_MAY_CHANGE = ("labels", "out", "threads", "_stop_after_epochs")


def resume_differences(saved: dict, cfg: TrainConfig) -> list:
    """The TrainConfig fields whose value differs from the checkpoint's run, as 'name: saved -> now'.
    A resumed run must be the run that was killed: another option would silently change the loss
    balancing, the schedule or the views from the middle on."""
    now = json.loads(json.dumps(asdict(cfg)))      # tuples -> lists, as in the saved copy
    saved = json.loads(json.dumps(saved))
    # a field the checkpoint predates ran at its default; one this code does not know is an
    # option it cannot honour
    default = json.loads(json.dumps(asdict(TrainConfig(labels=cfg.labels, out=cfg.out))))
    changed = [f"{k}: {saved.get(k, default[k])!r} -> {now[k]!r}" for k in now
               if k not in RESUME_MAY_CHANGE and saved.get(k, default[k]) != now[k]]
    return changed + [f"{k}: {saved[k]!r} -> (unknown to this version)" for k in saved if k not in now]


def _device():
    """This process's device: its GPU under torchrun (LOCAL_RANK) when CUDA is there, else the CPU."""
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def _dist_info():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return world, rank


def backbone_blocks(backbone) -> list:
    """The backbone's blocks from the input side: its children, Sequential children expanded."""
    out = []
    for child in backbone.children():
        out.extend(child.children() if isinstance(child, torch.nn.Sequential) else [child])
    return [b for b in out if any(True for _ in b.parameters())]


def freeze(model, n_blocks: int) -> list:
    """Fix the first n_blocks backbone blocks (weights and BatchNorm statistics); returns them.
    Autograd then stops before them, which saves their whole backward pass."""
    blocks = backbone_blocks(unwrap(model).backbone)[:max(0, n_blocks)]
    for b in blocks:
        b.requires_grad_(False)
        b.eval()
    return blocks


@contextmanager
def batchnorm_frozen(model):
    """BatchNorm layers in eval mode inside the block: they normalise with their running
    statistics and do not update them.  For the whole-frame pass: a couple of frames are too
    few for batch statistics, and the running ones should be those of the views' batches."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.training]
    for m in bns:
        m.eval()
    try:
        yield
    finally:
        for m in bns:
            m.train()


def lr_at(step, total, cfg: TrainConfig):
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def split_examples(examples, val_fraction, seed):
    """Hold out contiguous blocks of frames (neighbouring frames are near-duplicates)."""
    if val_fraction <= 0:
        return examples, []
    block = 50
    keys = sorted({(e.drive, e.frame // block) for e in examples})
    rng = np.random.default_rng(seed + 7)
    n_val = max(1, int(round(val_fraction * len(keys))))
    val_keys = {keys[i] for i in rng.choice(len(keys), size=min(n_val, len(keys) - 1), replace=False)}
    train = [e for e in examples if (e.drive, e.frame // block) not in val_keys]
    val = [e for e in examples if (e.drive, e.frame // block) in val_keys]
    return train, val


@torch.no_grad()
def validate(model, store, examples, cfg: TraceNetConfig, frozen=(), max_views=300):
    """Top-1 and multi-label accuracy on standard views of held-out labelled frames."""
    from train.dataset import to_tensor
    from train.model.photometric import frame_statistics
    from train.views import standard_view

    model.eval()
    exs = examples[:: max(1, len(examples) // max_views)]
    right1 = right_ml = 0
    for i in range(0, len(exs), 32):
        chunk = exs[i:i + 32]
        crops, stats = [], []
        for e in chunk:
            img = store.image(e.drive, e.frame)
            x0, y0 = standard_view(img.shape[:2], e.label, cfg.view_size)
            crops.append(np.ascontiguousarray(img[y0:y0 + cfg.view_size, x0:x0 + cfg.view_size]))
            if cfg.photometric_norm != "none":  # the view is normalised with its frame's statistics
                stats.append(frame_statistics(img, cfg.mean, cfg.std))
        device = next(model.parameters()).device
        given = torch.from_numpy(np.stack(stats)).to(device) if stats else None
        out = model(to_tensor(crops, cfg.mean, cfg.std).to(device), given)
        cls = torch.tensor([e.label.cls for e in chunk], device=device)
        right1 += int((out["top1"].argmax(1) == cls).sum())
        p = torch.sigmoid(out["ml"]) >= cfg.threshold
        right_ml += int(p[torch.arange(len(chunk)), cls].sum())  # the assigned class found
    model.train()
    for b in frozen:
        b.eval()
    n = max(1, len(exs))
    return {"val_top1": right1 / n, "val_ml_recall": right_ml / n}


def _keep_rows_up_to(csv_path, epochs: int) -> None:
    """On --resume: metrics.csv keeps the rows of the epochs the checkpoint holds.  A row is
    appended before its checkpoint is written, so a kill between the two (or in the middle of
    the append) left a row the resumed run writes again."""
    header, *rows = csv_path.read_text().splitlines()
    n_fields = len(header.split(","))

    def held(row):   # a whole row (a cut-off append has fewer fields) of an epoch up to `epochs`
        fields = row.split(",")
        return len(fields) == n_fields and fields[0].isdigit() and int(fields[0]) <= epochs

    atomic_write_text(csv_path, "\n".join([header, *filter(held, rows)]) + "\n")


def _plot_curves(csv_path, png_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for k in [f for f in ("loss_ml", "loss_distance", "loss_top1", "loss_centre") if f in rows[0]]:
        ys = [float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows]
        ax[0].plot(ep, ys, label=k[5:])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("epoch")
    ax[0].set_title("training losses")
    ax[0].legend()
    for k in ("val_top1", "val_ml_recall"):
        ax[1].plot(ep, [float(r[k]) for r in rows], label=k)
    ax[1].set_ylim(0, 1)
    ax[1].set_xlabel("epoch")
    ax[1].set_title("validation (standard views)")
    ax[1].legend()
    fig.tight_layout()
    with atomic_path(png_path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _step(opt, total, average, model, parts, sums, counts) -> None:
    """One optimiser step on the step's loss; the raw loss parts go into the epoch's sums."""
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()
    if average is not None:
        average.update(unwrap(model))
    for k, v in parts.items():
        if v is not None:
            sums[k] = sums.get(k, 0.0) + v
            counts[k] = counts.get(k, 0) + 1


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True, overwrite: bool = False) -> Path:
    """Train into cfg.out -> its last.pt.  A folder that already holds a run (last.pt) is
    continued with resume=True, replaced with overwrite=True, and refused otherwise: a fresh
    run there would overwrite the first one's checkpoint epoch by epoch (a forgotten
    --resume).  Both: continue it when it is this run (same options and labels), else replace
    it (what `tracenet demo` passes: a killed stage continues, a changed one starts over)."""
    world, rank = _dist_info()
    # the checkpoint is read only to say what a refused folder holds (a resume reads it anyway)
    if not (resume or overwrite) and (held := _run_in(Path(cfg.out))):
        # every rank sees the same folder, so every rank refuses (none waits in a barrier)
        raise ValueError(f"{cfg.out}: holds a training run ({held}); --resume continues it, --overwrite "
                         "replaces it, or train into another --out")
    frames_only = cfg.batch_size == 0   # whole frames only: one forward pass per step, BatchNorm trains on them
    if frames_only and cfg.full_frames < 1:
        raise ValueError("--batch 0 trains on whole frames only: give --full-frames N (N >= 1)")
    if cfg.teacher and (cfg.oracle or not cfg.full_frames):
        raise ValueError("--teacher sets the targets of whole frames: give --full-frames N, and not --oracle-truth")
    if cfg.absence_views and (frames_only or cfg.oracle):
        # whole frames have no views to cut, and an oracle run's views take truth's targets,
        # which an absence view has none of
        raise ValueError("--absence-views cuts views from absences-only frames: not with --batch 0 or --oracle-truth")
    if world > 1 and cfg.full_frames:
        # two forward passes per step (views, whole frames) before one backward: not what
        # DistributedDataParallel's gradient hooks expect
        raise ValueError("--full-frames runs in one process only, not under torchrun")
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        if torch.cuda.is_available():   # this process's GPU, for NCCL's own tensors too (the loss balance)
            torch.cuda.set_device(_device())
        torch.distributed.init_process_group(backend)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # one run per folder: a second training into this --out would overwrite the first one's
    # checkpoints and delete its half-written ones as stale; the ranks of one torchrun run share it
    with folder_lock(out, "training") if rank == 0 else nullcontext():
        return _train_into(out, cfg, resume, progress, world, rank, frames_only, overwrite)


def _run_in(out: Path) -> str:
    """'' when `out` holds no training run, else what it holds ("last.pt, epoch 3 of 10")."""
    last = out / "last.pt"
    if not last.is_file():
        return ""
    try:
        p = read_payload(last)
        return f"last.pt, epoch {p['epoch'] + 1} of {p['extra']['train_config']['epochs']}"
    except (TraceNetError, KeyError, TypeError):
        return "last.pt"


def _train_into(out: Path, cfg: TrainConfig, resume: bool, progress: bool, world: int, rank: int,
                frames_only: bool, overwrite: bool = False) -> Path:
    """train() once its checks have passed and it holds `out`."""
    last = out / "last.pt"
    if rank == 0:
        for stale in remove_stale_temps(last):  # a kill inside torch.save (~90 MB for vgg16 each)
            print(f"removed {stale.name}, a checkpoint half-written when an earlier run was killed")
        for name, suffix in (("metrics.csv", ".tmp"), ("learning-curves.png", ".png"), ("train-config.json", ".tmp")):
            remove_stale_temps(out / name, suffix)   # a kill inside their atomic writes

    mcfg = TraceNetConfig.from_dict(dict(cfg.model)) if cfg.model else TraceNetConfig()
    payload = read_payload(last) if resume and last.exists() else None
    if resume and payload is None and rank == 0:
        print(f"no checkpoint at {last}: starting fresh")
    # what the labels say, not where they lie: --resume may read them from another folder, but
    # not other labels (a re-run of tracenet label into the same folder, another index)
    drive_paths, examples = examples_from_labels(cfg.labels)
    absences = absences_from_labels(cfg.labels) if cfg.absence_views else []
    # (the absences join the digest only when used: runs without them keep their digest)
    labels_digest = hashlib.sha256(repr(([p.name for p in drive_paths], examples, *([absences] if absences else [])))
                                   .encode()).hexdigest()
    other = ""   # why the run in `out` is not this run
    if payload is not None and not {"train_config", "balancer"} <= set(payload.get("extra", {})):
        other = "not a checkpoint of tracenet train (no saved options or loss balance)"
    elif payload is not None and (changed := resume_differences(payload["extra"]["train_config"], cfg)):
        other = f"the options differ from the run it continues ({'; '.join(changed)})"
    elif payload is not None and payload["extra"].get("labels_digest", labels_digest) != labels_digest:
        other = (f"the labels in {cfg.labels} are not those the run was trained on (tracenet label re-run, "
                 "or another labels index)")
    if other and not overwrite:
        raise ValueError(f"--resume {last}: {other}; resume with the same options and labels, "
                         "train into another --out, or add --overwrite to replace it")
    if other:   # --resume --overwrite: continue this run, or replace another one
        if rank == 0:
            print(f"--resume {last}: {other}: replacing it (--overwrite)")
        payload = None
    replacing = overwrite and payload is None
    start = read_payload(cfg.init) if cfg.init and payload is None else None
    if payload is not None or start is not None:
        mcfg = TraceNetConfig.from_dict(dict((payload or start)["model_args"]))
    torch.manual_seed(cfg.seed)
    model = build_model(mcfg, load_pretrained=payload is None and start is None)
    if start is not None:
        model.load_state_dict(start["model"])
    average = None
    if payload is not None:
        # with a weight average the checkpoint's "model" is the average; the trained weights
        # it continues from are kept beside it
        model.load_state_dict(payload["extra"].get("trained_weights", payload["model"]))

    held = {i for i, p in enumerate(drive_paths) if p.name in set(cfg.hold_out)}
    if len(held) != len(set(cfg.hold_out)):
        found = {drive_paths[i].name for i in held}
        raise ValueError(f"--hold-out {', '.join(sorted(set(cfg.hold_out) - found))}: no such drive in {cfg.labels}")
    examples = [e for e in examples if e.drive not in held]
    absences = [a for a in absences if a.drive not in held]
    if cfg.absence_views and not absences:
        raise ValueError(f"--absence-views: {cfg.labels} has no absences-only frames"
                         + (" outside the held-out drives" if held else "")
                         + " (label the drives with tracenet label --absent-unseen-turn)")
    labelled = examples
    keep = downsample_straight([e.label.cls for e in examples], cfg.straight_keep, cfg.seed)
    examples = [examples[i] for i in keep]
    train_ex, val_ex = split_examples(examples, cfg.val_fraction, cfg.seed)
    store = FrameStore(drive_paths)
    check_against_drives(cfg.labels, store.drives)
    if cfg.oracle:
        lacking = [str(p) for p, d in zip(drive_paths, store.drives) if d.truth is None]
        if lacking:
            raise ValueError(f"oracle training needs truth.jsonl; missing in {', '.join(lacking)}")
    frame_pool, source = None, ""
    if cfg.teacher or (frames_only and cfg.oracle):
        # whole frames from every frame of the training drives, labelled or not (the decoder
        # meets them all), but none of the validation frames
        train_drives = [d for d in range(len(drive_paths)) if d not in held]
        skip = {(e.drive, e.frame) for e in val_ex}
        if cfg.teacher:
            from train.teacher import teacher_scores

            scores = teacher_scores(cfg.teacher, [store.drives[d] for d in train_drives], CLASSES, out,
                                    threads=cfg.threads or 2, show_progress=progress and rank == 0)
            frame_pool = teacher_examples(labelled, train_drives, dict(zip(train_drives, scores)),
                                          *cfg.teacher_band, skip)
            source = f"teacher {cfg.teacher}"
        else:   # the fully supervised whole-frame upper bound
            frame_pool, source = truth_examples(store.drives, train_drives, skip), "their truth"
    augmenter = None
    if cfg.augment != "none":
        from train.augment import Augmenter

        augmenter = Augmenter(cfg.augment)
    zone_neg = None
    att = model.layout((mcfg.view_size, mcfg.view_size)).attention  # cell centres of a view
    if cfg.zone_negatives:
        zone_neg = (att.stride, (att.offset, att.row_offset), cfg.zone_margin)
    if cfg.full_frames:
        sizes = {}
        for d in sorted({e.drive for e in (frame_pool or train_ex)}):
            sizes.setdefault(store.image(d, 0).shape[:2], str(drive_paths[d]))
        if len(sizes) > 1:   # whole frames are stacked into one batch tensor
            raise ValueError("--full-frames needs drives of one frame size: " + ", ".join(
                f"{name} is {w}x{h}" for (h, w), name in sizes.items()))
    sampler = ViewSampler(store, train_ex, mcfg.view_size, tuple(cfg.views), True, cfg.class_balanced,
                          augmenter, mcfg.mean, mcfg.std, zone_neg, mcfg.safe_zone_hw, cfg.oracle,
                          frame_stats=mcfg.photometric_norm != "none", extra_anchor=cfg.extra_anchor,
                          frame_examples=frame_pool, centres=centre_classes(cfg.centre_loss),
                          absences=absences, absence_views=cfg.absence_views)
    loss_fn = TraceNetLoss(("ml",) if frames_only else cfg.branch_names(), pu_prior=cfg.pu_prior,
                           pos_weight=cfg.ml_pos_weight,
                           centre_cells=(att.stride, att.offset, att.row_offset) if centre_classes(cfg.centre_loss) else None,
                           centre_sigma_px=att.stride / 2, centre_weight=cfg.centre_weight,
                           centre_apart=mcfg.centre_head)
    # Before the optimiser exists, so its state lives where the weights do.
    # channels_last: oneDNN's depthwise convolutions are ~1.6x faster than NCHW on CPU,
    # forward and backward (measured on this machine; docs/benchmarks.md).
    device = _device()
    model = model.to(device, memory_format=torch.channels_last)
    frozen = freeze(model, cfg.freeze_blocks)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    if cfg.ema_decay:
        average = WeightAverage(unwrap(model), cfg.ema_decay)
    start_epoch = 0
    if payload is not None:
        opt.load_state_dict(payload["optimizer"])
        ex = payload["extra"]
        loss_fn.balancer.load_state_dict(ex["balancer"])
        if average is not None and "weight_average" in ex:
            average.load_state_dict(ex["weight_average"], payload["model"])
        start_epoch = int(payload["epoch"]) + 1
    ddp = model
    if world > 1:
        ddp = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)

    if rank == 0:
        print(f"training {mcfg.backbone} (x{mcfg.width_mult}, pretrained={unwrap(model).backbone.pretrained}) on "
              f"{len(train_ex)} labelled frames {sampler.class_counts()} "
              f"({sum(1 for e in train_ex if e.extras)} with extras from other drives, "
              f"{sum(1 for e in train_ex if e.absent)} with absent directions), {len(val_ex)} held out; "
              + (f"whole frames from {len(frame_pool)} frames of the training drives on {source}; "
                 if frame_pool is not None else "")
              + (f"{100 * cfg.absence_views:g}% of the views from {len(absences)} absences-only frames; "
                 if cfg.absence_views else "")
              + f"{cfg.epochs} epochs x {cfg.steps_per_epoch} steps x {cfg.batch_size} views"
              + (f" + {cfg.full_frames} whole frames" if cfg.full_frames else "") + f" x {world} process(es)")
        if replacing:
            # the old run goes now, once every check has passed (a typo must not cost it), and
            # before the first write: its checkpoint beside the new run's metrics would be
            # resumed as if it were the new run's after a kill in the first epoch
            for name in ("last.pt", "metrics.csv", "learning-curves.png", "train-config.json"):
                (out / name).unlink(missing_ok=True)
        atomic_write_text(out / "train-config.json", json.dumps(asdict(cfg), indent=2))
    csv_path = out / "metrics.csv"
    fields = ["epoch", "step", "seconds", "lr", "loss_ml", "loss_distance", "loss_top1",
              *(["loss_centre"] if centre_classes(cfg.centre_loss) else []), "val_top1", "val_ml_recall"]
    if rank == 0 and (start_epoch == 0 or not csv_path.exists()):
        atomic_write_text(csv_path, ",".join(fields) + "\n")
    elif rank == 0:
        _keep_rows_up_to(csv_path, start_epoch)
    total_steps = cfg.epochs * cfg.steps_per_epoch
    model.train()
    for b in frozen:
        b.eval()
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.time()
        # One generator per (seed, rank, epoch): a resumed run draws exactly the views the
        # uninterrupted run would have drawn, with no RNG state to save.
        rng = np.random.default_rng([cfg.seed, rank, epoch])
        sums, counts = {}, {}
        steps = range(cfg.steps_per_epoch)
        if progress and rank == 0:
            from tqdm import tqdm

            steps = tqdm(steps, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False, ncols=90)
        for s in steps:
            step = epoch * cfg.steps_per_epoch + s
            for g in opt.param_groups:
                g["lr"] = lr_at(step, total_steps, cfg)
            if frames_only:
                xf, yf = sampler.full_batch(rng, cfg.full_frames)   # (F, 3, H, W), (F, K)
                xf = xf.to(device).contiguous(memory_format=torch.channels_last)
                total, parts, _ = loss_fn(ddp(xf), {"ml": yf.to(device)})
                _step(opt, total, average, model, parts, sums, counts)
                continue
            x, targets, _ = sampler.batch(rng, cfg.batch_size)
            x = x.to(device).contiguous(memory_format=torch.channels_last)
            targets = {k: v.to(device) for k, v in targets.items()}
            stats = targets.pop("frame_stats", None)  # (N, 2, 3) with photometric normalisation
            lift = targets.pop("lift")                # (N,) view bottom -> frame bottom, px
            full = None
            if cfg.full_frames:
                xf, yf = sampler.full_batch(rng, cfg.full_frames)   # (F, 3, H, W), (F, K)
                xf = xf.to(device).contiguous(memory_format=torch.channels_last)
                with batchnorm_frozen(model):
                    full = (ddp(xf)["ml"], yf.to(device))
            outputs = ddp(x, stats, lift, head_only_maps=cfg.centre_head_only and bool(centre_classes(cfg.centre_loss)),
                          centre_detached=not cfg.centre_head_grad)
            total, parts, _ = loss_fn(outputs, targets, full)
            _step(opt, total, average, model, parts, sums, counts)
        mean = {k: sums[k] / counts[k] for k in sums}
        if rank == 0:
            shipped = average.model if average is not None else unwrap(model)   # what the checkpoint holds
            val = validate(shipped, store, val_ex, mcfg, frozen) if val_ex else {"val_top1": float("nan"),
                                                                         "val_ml_recall": float("nan")}
            row = {"epoch": epoch + 1, "step": (epoch + 1) * cfg.steps_per_epoch, "seconds": round(time.time() - t0, 1),
                   "lr": f"{opt.param_groups[0]['lr']:.2e}", "loss_ml": mean.get("ml", ""),
                   "loss_distance": mean.get("distance", ""), "loss_top1": mean.get("top1", ""),
                   "loss_centre": mean.get("centre", ""), **val}
            with open(csv_path, "a") as f:
                f.write(",".join(str(row[k]) for k in fields) + "\n")
                # on disk before the checkpoint that follows it: after a power cut last.pt is
                # never an epoch ahead of its metrics (a resume then keeps rows up to last.pt's)
                f.flush()
                os.fsync(f.fileno())
            print(f"epoch {epoch + 1}/{cfg.epochs}  " + "  ".join(
                f"{k} {v:.3f}" for k, v in mean.items()) + f"  val top-1 {val['val_top1']:.3f}"
                  f"  val ml-recall {val['val_ml_recall']:.3f}  ({row['seconds']} s)", flush=True)
            extra = {"balancer": loss_fn.balancer.state_dict(), "train_config": asdict(cfg),
                     "classes": list(CLASSES), "val": val, "labels_digest": labels_digest}
            if average is not None:
                extra |= {"weight_average": average.state_dict(), "trained_weights": unwrap(model).state_dict()}
            save_checkpoint(last, shipped, mcfg, opt, epoch=epoch, extra=extra)
            _plot_curves(csv_path, out / "learning-curves.png")
        if world > 1:
            torch.distributed.barrier()
        if cfg._stop_after_epochs and epoch + 1 - start_epoch >= cfg._stop_after_epochs:
            break
    if world > 1:
        torch.distributed.destroy_process_group()
    return last
