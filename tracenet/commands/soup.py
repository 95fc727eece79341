"""tracenet soup CHECKPOINT... --out soup.pt: the mean of the weights of runs from one start (train/soup.py)."""

HELP = "average the weights of training runs that differ only in --seed (one net, an ensemble's accuracy)"
DESCRIPTION = (
    "Average the weights of two or more checkpoints trained with one recipe, on one labels set, from one "
    "random start of the new layers (`tracenet train ... --seed S --init-seed 0`), into one checkpoint that "
    "exports and evaluates like any other. Runs from different starts, recipes or labels are refused: "
    "their mean is not a trained net (docs/guide-training.md, 'Averaging runs').")


def add_arguments(p):
    p.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help="last.pt of each run (two or more)")
    p.add_argument("--out", required=True, help="the averaged checkpoint (written atomically)")


def run(args) -> int:
    from train.soup import make_soup

    payload = make_soup(args.checkpoints, args.out)
    soup = payload["extra"]["soup"]
    print(f"{args.out}: mean of {len(args.checkpoints)} runs (seeds {', '.join(map(str, soup['seeds']))}, "
          f"new layers from seed {soup['init_seed']})")
    return 0
