"""A small tf buffer: transforms from /tf and /tf_static, looked up between any two frames.

tf is a tree (each child has one parent). Dynamic edges are time series, interpolated like
drive-log poses (linear in translation, slerp in rotation); static edges are constant. A lookup
composes the chain from each frame up to their common root.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.camera import quat_to_matrix
from runtime.drivelog import Poses

from .common import ImporterError, increasing_mask


def frame_name(frame_id: str) -> str:
    return str(frame_id).lstrip("/")  # ROS 1 style "/base_link" is the same frame


@dataclass
class Edge:
    parent: str
    static: bool
    t_ns: list = field(default_factory=list)
    p: list = field(default_factory=list)
    q: list = field(default_factory=list)
    series: Poses | None = None

    def freeze(self, origin_ns: int):
        if self.static:  # tf2: a later /tf_static message replaces the transform, whatever its stamp
            self.t_ns, self.p, self.q = self.t_ns[-1:], self.p[-1:], self.q[-1:]
        t = np.array(self.t_ns, dtype=np.int64)
        order = np.argsort(t, kind="stable")
        t, p, q = t[order], np.array(self.p)[order], np.array(self.q)[order]
        keep = increasing_mask(t)
        t, p, q = t[keep], p[keep], q[keep]
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.t_ns = t
        self.series = Poses((t - origin_ns) / 1e9, p, q)

    def at(self, times_s: np.ndarray):
        """(p (N, 3), R (N, 3, 3), valid (N,)) of the child in the parent at times_s."""
        n = len(times_s)
        s = self.series
        if self.static or len(s) == 1:  # a static edge: its latest value holds at all times
            return np.repeat(s.p[-1:], n, 0), np.repeat(quat_to_matrix(s.q[-1])[None], n, 0), np.ones(n, bool)
        p, q, valid = s.interpolate(times_s)
        q = np.where(valid[:, None], q, [0.0, 0.0, 0.0, 1.0])
        return p, quat_to_matrix(q), valid


class TfBuffer:
    def __init__(self):
        self.edges: dict[str, Edge] = {}  # child frame -> edge to its parent
        self.origin_ns: int | None = None

    def add(self, tf_msg, static: bool, where: str, stamp_ns: int | None = None) -> None:
        """Add every TransformStamped of a deserialized tf2_msgs/TFMessage (at stamp_ns if given,
        e.g. the bag's receive time, else at each transform's header stamp)."""
        for ts in tf_msg.transforms:
            parent, child = frame_name(ts.header.frame_id), frame_name(ts.child_frame_id)
            edge = self.edges.get(child)
            if edge is None:
                edge = self.edges[child] = Edge(parent, static)
            elif edge.parent != parent:
                raise ImporterError(f"{where}: frame '{child}' has two parents in tf ('{edge.parent}' and "
                                    f"'{parent}'); tf must be a tree")
            stamp = ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec if stamp_ns is None else stamp_ns
            tr, rot = ts.transform.translation, ts.transform.rotation
            edge.t_ns.append(stamp)
            edge.p.append([tr.x, tr.y, tr.z])
            edge.q.append([rot.x, rot.y, rot.z, rot.w])

    def freeze(self, origin_ns: int) -> None:
        self.origin_ns = origin_ns
        for e in self.edges.values():
            e.freeze(origin_ns)

    def describe(self, static_only: bool = False) -> str:
        pairs = sorted(f"{e.parent}->{c}" for c, e in self.edges.items() if e.static or not static_only)
        return ", ".join(pairs) if pairs else "none"

    def _chain(self, frame: str, static_only: bool):
        """[(child, edge), ...] from frame up to its root."""
        chain, seen = [], {frame}
        while frame in self.edges and (self.edges[frame].static or not static_only):
            edge = self.edges[frame]
            chain.append((frame, edge))
            frame = edge.parent
            if frame in seen:
                raise ImporterError(f"tf has a cycle through frame '{frame}'")
            seen.add(frame)
        return chain, frame

    def path(self, target: str, source: str, static_only: bool = False):
        """The edges from `target` and from `source` up to their common ancestor, or an error."""
        up_t, root_t = self._chain(target, static_only)
        up_s, root_s = self._chain(source, static_only)
        if root_t != root_s:
            kind = "tf_static" if static_only else "tf"
            raise ImporterError(f"no {kind} path between frames '{target}' and '{source}' "
                                f"(transforms in {kind}: {self.describe(static_only)})")
        # cut both chains at their lowest common frame
        frames_t = [target] + [e.parent for _, e in up_t]
        frames_s = [source] + [e.parent for _, e in up_s]
        common = next(f for f in frames_t if f in frames_s)
        return up_t[: frames_t.index(common)], up_s[: frames_s.index(common)]

    def dynamic_times(self, target: str, source: str) -> np.ndarray:
        """Timestamps (ns) of the busiest moving edge between the frames: where poses are known."""
        up_t, up_s = self.path(target, source)
        moving = [e for _, e in up_t + up_s if not e.static and len(e.t_ns) > 1]
        if not moving:
            raise ImporterError(f"nothing moves between tf frames '{target}' and '{source}'; "
                                f"are these the world and base frames?")
        return max(moving, key=lambda e: len(e.t_ns)).t_ns

    def lookup(self, target: str, source: str, t_ns, static_only: bool = False):
        """Pose of `source` in `target` at times t_ns: (p (N, 3), R (N, 3, 3), valid (N,))."""
        t_ns = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))
        times = (t_ns - self.origin_ns) / 1e9
        up_t, up_s = self.path(target, source, static_only)
        pt, rt, vt = self._compose(up_t, times)
        ps, rs, vs = self._compose(up_s, times)
        # T_target_source = inv(T_common_target) T_common_source
        rt_inv = np.transpose(rt, (0, 2, 1))
        r = rt_inv @ rs
        p = np.einsum("nij,nj->ni", rt_inv, ps - pt)
        return p, r, vt & vs

    @staticmethod
    def _compose(chain, times):
        """T_ancestor_frame for a chain [(frame, edge to parent), ...] going up."""
        n = len(times)
        p, r, valid = np.zeros((n, 3)), np.repeat(np.eye(3)[None], n, 0), np.ones(n, bool)
        for _, edge in chain:  # T_parent_frame = T_parent_child @ T_child_frame
            ep, er, ev = edge.at(times)
            p = np.einsum("nij,nj->ni", er, p) + ep
            r = er @ r
            valid &= ev
        return p, r, valid
