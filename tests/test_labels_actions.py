"""HMM states -> actions, the 5-state folding, and turn cleaning."""
import numpy as np

from train.labels.actions import LEFT, RIGHT, STRAIGHT, classify_states, describe
from train.labels.pipeline import clean_turns


def test_five_states_are_reported_and_folded_onto_three_classes():
    means = {0: -0.35, 1: -0.15, 2: 0.0, 3: 0.12, 4: 0.33}
    z = np.repeat(list(means), 40)
    values = np.array([means[k] for k in z]) + np.random.default_rng(0).normal(0, 0.01, len(z))
    infos, cls_of = classify_states(values, z, straight_below=0.05)
    assert cls_of == {0: RIGHT, 1: RIGHT, 2: STRAIGHT, 3: LEFT, 4: LEFT}
    stages = [s.stage for s in infos]
    assert stages == ["right", "weakly-right (turn-in/out)", "straight", "weakly-left (turn-in/out)", "left"]
    text = "\n".join(describe(infos, "rad/s"))
    assert "5 HMM states (2 turn-in/out stages folded onto their turns)" in text
    assert "weakly-left (turn-in/out) => left" in text


def test_three_states_need_no_folding():
    z = np.repeat([0, 1, 2], 10)
    infos, cls_of = classify_states(np.repeat([0.3, 0.01, -0.3], 10), z, 0.05)
    assert cls_of == {0: LEFT, 1: STRAIGHT, 2: RIGHT}
    assert describe(infos, "rad/s")[0] == "3 HMM states"


def yaw_of(cls, strength, rate=0.1):
    """Yaw that turns at `rate` x strength per sample where cls says turn (left positive)."""
    sign = np.where(cls == LEFT, 1.0, np.where(cls == RIGHT, -1.0, 0.0))
    return np.cumsum(sign * strength * rate)


def test_turn_in_stages_next_to_a_turn_are_trimmed():
    cls = np.array([0] * 10 + [1] * 4 + [1] * 20 + [1] * 4 + [0] * 10)
    strength = np.array([0.0] * 10 + [0.1] * 4 + [0.33] * 20 + [0.12] * 4 + [0.0] * 10)
    out = clean_turns(cls, strength, yaw_of(cls, strength), 0.5, np.radians(25), 6)
    assert out[10:14].tolist() == [0] * 4 and out[34:38].tolist() == [0] * 4
    assert out[14:34].tolist() == [1] * 20


def test_a_bend_of_weak_states_only_is_kept_and_swerves_are_dropped():
    cls = np.array([0] * 10 + [2] * 30 + [0] * 10 + [1] * 6 + [0] * 10)
    strength = np.array([0.0] * 10 + [0.2] * 30 + [0.0] * 10 + [0.12] * 6 + [0.0] * 10)
    out = clean_turns(cls, strength, yaw_of(cls, strength), 0.5, np.radians(25), 6)
    assert out[10:40].tolist() == [2] * 30  # 30 x 0.02 rad = 34 deg: a bend
    assert out[50:56].tolist() == [0] * 6  # 6 x 0.012 rad = 4 deg: a swerve


def test_short_straight_gaps_inside_a_turn_are_closed():
    cls = np.array([0] * 5 + [1] * 15 + [0] * 2 + [1] * 15 + [0] * 5)
    strength = np.where(cls == 1, 0.3, 0.0)
    out = clean_turns(cls, strength, yaw_of(cls, strength), 0.5, np.radians(25), 6)
    assert out[5:37].tolist() == [1] * 32
    assert clean_turns(np.zeros(0, dtype=int), np.zeros(0), np.zeros(0), 0.5, 0.4, 6).size == 0
