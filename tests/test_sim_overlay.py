"""runtime/overlay.py: affordances drawn where and how the items say."""
import numpy as np
import pytest

from runtime.overlay import COLORS, draw_affordances


def blank():
    return np.full((314, 628, 3), 90, np.uint8)


def test_truth_squares_sit_at_the_attention_centres_in_the_paper_colours():
    items = [{"direction": "straight", "visible": True, "u": 300.0, "v": 120.0, "distance_m": 15.0},
             {"direction": "left", "visible": True, "u": 100.4, "v": 150.6, "distance_m": 8.1},
             {"direction": "right", "visible": False, "distance_m": 3.0}]
    img = draw_affordances(blank(), items, "truth")
    assert tuple(img[120, 300]) == COLORS["straight"] == (0, 200, 0)
    assert tuple(img[151, 100]) == COLORS["left"] == (255, 0, 0)
    # the invisible right turn has no square: red appears only in the header text
    red = np.all(img == COLORS["right"], axis=2)
    assert red[40:].sum() == 0 and red[:30].sum() > 0


def test_label_and_prediction_styles_are_hollow():
    it = [{"direction": "right", "u": 400, "v": 200, "distance_m": 5.0}]
    for style in ("label", "prediction"):
        img = draw_affordances(blank(), it, style, header=False)
        assert tuple(img[200, 408]) == COLORS["right"]       # the outline
        assert tuple(img[200 + 3, 400 - 5]) == (90, 90, 90)   # hollow inside
    img = draw_affordances(blank(), it, "prediction", header=False)
    assert tuple(img[200, 400]) == COLORS["right"]            # the cross


def test_bad_items_are_refused():
    with pytest.raises(ValueError, match="direction"):
        draw_affordances(blank(), [{"direction": "up", "u": 1, "v": 1}])
    with pytest.raises(ValueError, match="style"):
        draw_affordances(blank(), [], "fancy")
