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
