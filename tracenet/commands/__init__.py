"""One module per `tracenet` subcommand: add_arguments(parser) and run(args) (tracenet/cli.py)."""
import argparse
import math


def finite_float(text: str) -> float:
    """argparse type: a float that is a number (float() also reads 'nan' and 'inf', and NaN
    passes every `x <= 0` check after it)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return x


def seed_int(text: str) -> int:
    """argparse type: a random seed, an integer >= 0 (numpy refuses a negative one with a message
    that names no option)."""
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if x < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return x


def check_output_file(option: str, path, makes_folder: bool = False) -> None:
    """An output file's place, checked before the work: not a folder, and in a folder that exists
    unless its writer makes it (found only at the end of a run, these left FILE.partial behind
    or named the temp file)."""
    import os

    if path is None:
        return
    if os.path.isdir(path):
        raise ValueError(f"{option} {path}: is a folder; give a file name")
    folder = os.path.dirname(os.path.abspath(path))
    if not makes_folder and not os.path.isdir(folder):
        raise ValueError(f"{option} {path}: no folder {folder} to write it in")
