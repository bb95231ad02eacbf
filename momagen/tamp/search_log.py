"""The rerun view of one attempt's search: why attempt k failed, readable in the viewer in a minute.

Everything an attempt logs lies under ``attempts/<k>/`` and on its own stretch of the ``search``
timeline (a node counter over the whole recording, beside an ``attempt`` timeline holding ``k``):

    attempts/<k>/scene/<body>            the sampled scene, logged at the attempt's first tick
    attempts/<k>/search                  one line per node, tagged ``[p<phase> #<candidate>]``, logged
                                         ``[tried]`` and then ``[ok]`` / ``[fail]`` / ``[kept]``
    attempts/<k>/failures                one ERROR mark per failing node (the time panel's failure row)
    attempts/<k>/highlight               red boxes round the colliding links and bodies of a failing node
    attempts/<k>/phase<i>/candidate_bases  the ranked base candidates, coloured by outcome, labelled
                                         with rank, score and first failure
    attempts/<k>/phase<i>/base_path      the base path driven
    attempts/<k>/result, .../summary     the failure class and a one-screen summary with the tally
    attempts/<k>/robot/<link>            the robot where each node puts it (candidate base, IK, torso);
                                         at the end, where the last failure put it, highlighted

The search never sees rerun: :class:`~.tree.SearchTree` calls :meth:`SearchLog.node` and
:meth:`SearchLog.outcome`, and the generator hands over candidates and paths.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from momagen.io.rerun_log import Recorder, RecordingBuffer
from momagen.planning.kinematics import Kinematics
from momagen.tamp.tree import SearchTree, tally_text
from momagen.world.bodies import Shape, shape_bounds
from momagen.world.robot import read_urdf_shapes
from momagen.world.scene import SceneSpec

GREY, GREEN, RED, AMBER = (0.6, 0.6, 0.6, 1.0), (0.1, 0.8, 0.2, 1.0), (0.9, 0.1, 0.1, 1.0), (1.0, 0.65, 0.0, 1.0)
EYE_BACK_M, EYE_UP_M = 1.6, 3.2  # the 3-D view looks down at the target from this far towards the room's centre, this high


def owner_boxes(shapes: Iterable[tuple[str, Sequence[Shape]]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per owner (link or body) with shapes: (centre (3,), half sizes (3,)) of the box round them all."""
    out = {}
    for name, items in shapes:
        if items:
            bounds = [shape_bounds(s) for s in items]
            lo, hi = np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)
            out[name] = ((lo + hi) / 2, (hi - lo) / 2)
    return out


@functools.cache
def link_boxes(urdf_path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:func:`owner_boxes` of a robot's collision shapes, read once per URDF (every attempt draws them)."""
    return owner_boxes(read_urdf_shapes(urdf_path, "collision").items())


def short(values: dict[str, Any] | None) -> str:
    """``k=v`` pairs of a node's values, floats to 3 decimals."""
    if not values:
        return ""
    parts = []
    for k, v in values.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.3f}")
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, float) for x in v):
            parts.append(f"{k}=[{', '.join(f'{x:.3f}' for x in v)}]")
        else:
            parts.append(f"{k}={v}")
    return " ".join(parts)


class SearchLog:
    """Logs one attempt (number ``index``, entity root ``root``) of a search to ``recorder``."""

    def __init__(self, recorder: Recorder | RecordingBuffer, root: str, index: int, kin: Kinematics, scene: SceneSpec) -> None:
        self.recorder, self.root, self.index, self.kin, self.scene = recorder, root, index, kin, scene
        spec = kin.spec
        self.spec = spec
        self.links: tuple[str, ...] = ()
        self.link_boxes = link_boxes(spec.urdf_path)
        self.body_boxes = owner_boxes((b.name, b.shapes) for b in scene.bodies)
        self.highlighted = False
        self.candidates: dict[int, list] = {}  # phase node -> its base candidates, in rank order
        self.look_target: np.ndarray | None = None

    def tick(self) -> None:
        self.recorder.set_time("attempt", self.index)
        self.recorder.tick("search")

    # ------------------------------------------------------------------ the attempt's start and end
    def begin(self) -> None:
        """The scene, at the attempt's first tick."""
        self.tick()
        self.recorder.log_scene(self.scene, root=f"{self.root}/scene")
        self.recorder.log_robot_model(self.spec, root=f"{self.root}/robot")
        self.links = self.recorder.robot_links

    def finish(self, tree: SearchTree, success: bool, failure: str | None, phase: int | None, reason: str,
               tally: dict[str, Any]) -> None:
        """The result line, the summary document with ``tally`` (:meth:`.SearchTree.tally`) and the
        attempt's blueprint tab."""
        self.tick()
        self._unhighlight()
        failed = tree.failed_leaves()
        if not success and failed:  # leave the robot where the last failure put it, its collisions boxed
            last = tree.graph.nodes[failed[-1]]
            if last["q"] is not None:
                self.draw_robot(last["q"])
            self.highlight(last["pairs"], last["q"])
        where = "" if phase is None else f" in phase {phase}"
        verdict = "success" if success else f"{failure}{where}"
        self.recorder.log_text(f"{self.root}/result", f"attempt {self.index}: {verdict} {reason}".strip(),
                               level="INFO" if success else "ERROR")
        bases = sum(len(c) for c in self.candidates.values())
        lines = [f"# attempt {self.index}: {'success' if success else 'failed'}", "",
                 f"**class** `{failure}`{where}" if not success else "**succeeded**", "",
                 f"**reason** {reason}" if reason else "", "",
                 f"**tally** {tally_text(tally)}", "",
                 f"{bases} base candidates in {len(self.candidates)} phase search(es); "
                 f"{tree.graph.number_of_nodes() - 1} search nodes"]
        if tally["causes"]:
            lines += ["", "| cause | failures |", "|---|---|", *(f"| {c} | {n} |" for c, n in tally["causes"].items())]
        if tally["bodies"]:
            lines += ["", "| colliding body | failures |", "|---|---|",
                      *(f"| {b} | {n} |" for b, n in tally["bodies"].items())]
        self.recorder.log_document(f"{self.root}/summary", "\n".join(lines))
        target = self.look_target if self.look_target is not None else np.zeros(3)
        title = f"attempt {self.index} {'ok' if success else '✗ ' + str(failure)}"
        self.recorder.add_attempt_view(self.root, title, target, self.eye(target), failed=not success)

    # ------------------------------------------------------------------ nodes
    def node(self, tree: SearchTree, node: int) -> None:
        """A new node: its line, the robot where it puts it, and, if it failed, its mark and highlight."""
        self.tick()
        self._unhighlight()
        data = tree.graph.nodes[node]
        if data["q"] is not None:
            self.draw_robot(data["q"])
        self._line(data)
        if data["kind"] == "base":
            self.log_candidates(tree, next(iter(tree.graph.predecessors(node))))

    def outcome(self, tree: SearchTree, node: int, logged: bool = True) -> None:
        """A ``tried`` node decided: its line again with the outcome (unless ``logged`` is False), and
        the candidate bases recoloured when it is one of them."""
        data = tree.graph.nodes[node]
        if logged:
            self.tick()
            self._unhighlight()
            self._line(data)
        if data["kind"] == "base":
            parent = next(iter(tree.graph.predecessors(node)))
            self.log_candidates(tree, parent)

    def _line(self, data: dict) -> None:
        tag = ("[-" if data["phase"] is None else f"[p{data['phase']}") + \
            ("" if data["cand"] is None else f" #{data['cand']}") + f" n{data['id']}]"
        text = f"{tag} {data['kind']} [{data['outcome']}] {data['reason']} {short(data['values'])}".strip()
        level = {"fail": "WARN", "kept": "INFO", "tried": "DEBUG"}.get(data["outcome"], "INFO")
        self.recorder.log_text(f"{self.root}/search", text, level=level)
        if data["outcome"] == "fail":
            self.recorder.log_text(f"{self.root}/failures", text, level="ERROR")
            self.highlight(data["pairs"], data["q"])

    # ------------------------------------------------------------------ the 3-D scene
    def draw_robot(self, q: np.ndarray) -> None:
        self.recorder.log_link_poses(self.kin.fk_many(q, list(self.links)), root=f"{self.root}/robot")

    def highlight(self, pairs: tuple, q: np.ndarray | None) -> None:
        """Red boxes round the colliding robot links (at ``q``) and scene bodies, labelled with the pair."""
        poses, halves, labels = [], [], []
        links = {x for p in pairs for x in p if x in self.link_boxes}
        T_links = self.kin.fk_many(q, sorted(links)) if q is not None and links else {}
        for a, b in pairs:
            for name in (a, b):
                if name in T_links:
                    T = T_links[name].copy()
                    centre, half = self.link_boxes[name]
                    T[:3, 3] = T[:3, :3] @ centre + T[:3, 3]
                elif name in self.body_boxes:
                    T = self.scene.body(name).T_world_body.copy()
                    centre, half = self.body_boxes[name]
                    T[:3, 3] = T[:3, :3] @ centre + T[:3, 3]
                else:
                    continue
                poses.append(T)
                halves.append(half)
                labels.append(f"{a} × {b}")
        if poses:
            self.recorder.log_boxes(f"{self.root}/highlight", poses, halves, RED, labels)
            self.highlighted = True

    def _unhighlight(self) -> None:
        if self.highlighted:
            self.recorder.clear(f"{self.root}/highlight")
            self.highlighted = False

    def eye(self, target: np.ndarray) -> np.ndarray:
        """Above the walls, ``EYE_BACK_M`` from ``target`` towards the middle of the floor."""
        floors = [b for b in self.scene.bodies if b.kind == "floor"]
        centre = floors[0].T_world_body[:3, 3] if floors else np.zeros(3)
        away = centre[:2] - target[:2]
        away = away / max(float(np.linalg.norm(away)), 1e-6)
        return np.array([target[0] + EYE_BACK_M * away[0], target[1] + EYE_BACK_M * away[1], target[2] + EYE_UP_M])

    def set_target(self, point: np.ndarray) -> None:
        """Where the attempt's 3-D view looks (the first phase's target)."""
        if self.look_target is None:
            self.look_target = np.asarray(point, float).copy()

    def set_candidates(self, tree: SearchTree, phase_node: int, candidates: list) -> None:
        self.candidates[phase_node] = list(candidates)
        self.log_candidates(tree, phase_node)

    def log_candidates(self, tree: SearchTree, phase_node: int) -> None:
        """The phase's base candidates as points: grey untried, amber being tried, green when a plan
        came from it, red when none did; labelled ``#rank score [first failure]``."""
        cands = self.candidates.get(phase_node)
        if not cands:
            return
        g = tree.graph
        nodes = {g.nodes[n]["cand"]: n for n in g.successors(phase_node) if g.nodes[n]["kind"] == "base"}
        colours, labels = [], []
        for rank, c in enumerate(cands):
            n = nodes.get(rank)
            outcome = g.nodes[n]["outcome"] if n is not None else "untried"
            colours.append({"ok": GREEN, "fail": RED, "tried": AMBER}.get(outcome, GREY))
            first = next((g.nodes[d] for d in sorted(nx.descendants(g, n)) if g.nodes[d]["outcome"] == "fail"), None) \
                if n is not None else None
            why = f" {first['kind']}: {first['cause']}" if first is not None else ""
            score = "source stance" if np.isinf(c.score) else f"{c.score:.2f}"
            labels.append(f"#{rank} {score}{why}")
        phase = g.nodes[phase_node]["phase"]
        self.recorder.log_points(f"{self.root}/phase{phase}/candidate_bases", np.array([[c.x, c.y, 0.02] for c in cands]),
                                 colors=np.array([[int(255 * v) for v in col] for col in colours], np.uint8),
                                 radius=0.04, labels=labels)

    def base_path(self, phase: int, path_xy: np.ndarray) -> None:
        self.recorder.log_path(f"{self.root}/phase{phase}/base_path",
                               np.column_stack([path_xy[:, :2], np.full(len(path_xy), 0.02)]))
