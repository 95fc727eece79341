"""Temporal filtering across frames, so that commands do not flicker.

Existence: k-of-n voting per direction (a direction exists when the decoder said so in at least
k of the last n processed frames).  Distance: exponential smoothing over the frames in which the
direction was seen, restarted when it reappears.  Probability: the mean over the window.  A gap
between frames longer than `reset_after_s` (camera lost, stale frames) clears the history: after
a fault the runtime needs k fresh frames before it drives again.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Filtered:
    direction: str
    exists: bool
    probability: float  # mean probability over the window
    distance_m: float  # smoothed
    votes: int  # frames of the window in which it existed
    u: float  # attention centre of the newest frame, model-input pixels
    v: float


class TemporalFilter:
    def __init__(self, classes, k=3, n=5, distance_alpha=0.5, reset_after_s=0.3):
        if not 1 <= k <= n:
            raise ValueError(f"k-of-n filter needs 1 <= k <= n, got k={k}, n={n}")
        self.classes, self.k, self.n = tuple(classes), k, n
        self.alpha, self.reset_after_s = distance_alpha, reset_after_s
        self.reset()

    def reset(self):
        self.window = {c: deque(maxlen=self.n) for c in self.classes}
        self.prob = {c: deque(maxlen=self.n) for c in self.classes}
        self.distance = {c: None for c in self.classes}
        self.last_time = None

    def update(self, affordances, t: float):
        """Add one frame's decoded affordances (runtime.decode.Affordance, classes order) seen at
        time t (seconds); returns {direction: Filtered}."""
        if self.last_time is not None and t - self.last_time > self.reset_after_s:
            self.reset()
        self.last_time = t
        out = {}
        for a in affordances:
            win, probs = self.window[a.direction], self.prob[a.direction]
            win.append(bool(a.exists))
            probs.append(float(a.probability))
            if a.exists:
                d = self.distance[a.direction]
                self.distance[a.direction] = a.distance_m if d is None else d + self.alpha * (a.distance_m - d)
            elif not any(win):
                self.distance[a.direction] = None  # gone from the whole window: start afresh
            votes = sum(win)
            dist = self.distance[a.direction]
            out[a.direction] = Filtered(a.direction, votes >= self.k, sum(probs) / len(probs),
                                        a.distance_m if dist is None else dist, votes, a.u, a.v)
        return out
