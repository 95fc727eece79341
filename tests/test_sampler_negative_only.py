"""ViewSampler.batch with negative views only, on frames where no negative view fits."""
import signal
from contextlib import contextmanager

import numpy as np
import pytest

from tests.train_factory import make_labelled_drives
from train.dataset import FrameStore, ViewSampler, examples_from_labels


@contextmanager
def deadline(seconds):
    def fail(*_):
        raise TimeoutError(f"still drawing views after {seconds} s")
    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_negative_views_only_on_frames_they_never_fit_raise_instead_of_hanging(tmp_path):
    # 320x240 frames: a 224 crop can never avoid a 90x160 safe zone, so no N view exists
    paths, examples = examples_from_labels(make_labelled_drives(tmp_path, width=320, height=240))
    sampler = ViewSampler(FrameStore(paths), examples, kinds=("N",))
    with deadline(20), pytest.raises(ValueError, match="no N view fits"):
        sampler.batch(np.random.default_rng(0), 2)


def test_negative_views_only_still_draw_where_they_fit(tmp_path):
    paths, examples = examples_from_labels(make_labelled_drives(tmp_path, width=640, height=240))
    sampler = ViewSampler(FrameStore(paths), examples, kinds=("N",))
    with deadline(20):
        x, targets, kinds = sampler.batch(np.random.default_rng(0), 4)
    assert kinds == ["N"] * 4 and x.shape == (4, 3, 224, 224)
