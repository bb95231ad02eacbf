"""Writing recorded step indices into a task file's annotation, and nothing else.

A source recording knows, per phase and arm, its ``mp_end_step`` and ``subtask_term_step``; the
rest of ``task.yaml`` (comments, field order, a ``sim:`` block after the annotation, anything an
author wrote) must come out as it went in. PyYAML has no round-trip mode, so the file is composed
into nodes (which carry their character positions) and only the text of those two scalars is
replaced; a step field that is absent (a task annotated before its first recording) is inserted
into its arm's mapping, flow (``{...}``) or block style.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from momagen.errors import SpecError

STEP_FIELDS = ("mp_end_step", "subtask_term_step")


def _get(node: yaml.MappingNode, key: str) -> tuple[yaml.Node, yaml.Node] | None:
    return next(((k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == key), None)


def with_recorded_steps(text: str, marks: list[dict[str, tuple[int, int]]], where: str | Path = "task.yaml") -> str:
    """``text`` (a task file) with each arm's step fields set from ``marks`` (per phase: side ->
    (mp_end_step, subtask_term_step)); raises :class:`SpecError` when the annotation does not have
    those phases and arms."""
    root = yaml.compose(text)
    ann = _get(root, "annotation") if isinstance(root, yaml.MappingNode) else None
    phases = _get(ann[1], "phases") if ann is not None and isinstance(ann[1], yaml.MappingNode) else None
    if phases is None or not isinstance(phases[1], yaml.SequenceNode):
        raise SpecError(where, "annotation.phases", "no annotation phases to write the recorded steps into")
    if len(phases[1].value) != len(marks):
        raise SpecError(where, "annotation.phases", f"the recording marked {len(marks)} phases, the file has "
                                                    f"{len(phases[1].value)}")
    edits: list[tuple[int, int, str]] = []  # (start, end, replacement) in the text
    for k, (phase, mark) in enumerate(zip(phases[1].value, marks)):
        for side, steps in mark.items():
            arm = _get(phase, side) if isinstance(phase, yaml.MappingNode) else None
            if arm is None or not isinstance(arm[1], yaml.MappingNode):
                raise SpecError(where, f"annotation.phases[{k}].{side}", "the recording moved this arm, the file "
                                                                        "annotates no subtask for it")
            node = arm[1]
            missing = []
            for name, value in zip(STEP_FIELDS, steps):
                found = _get(node, name)
                if found is None:
                    missing.append(f"{name}: {int(value)}")
                else:
                    edits.append((found[1].start_mark.index, found[1].end_mark.index, str(int(value))))
            if missing:
                edits.append(_insertion(text, node, missing))
    for start, end, new in sorted(edits, reverse=True):
        text = text[:start] + new + text[end:]
    return text


def _insertion(text: str, node: yaml.MappingNode, fields: list[str]) -> tuple[int, int, str]:
    """Where and what to insert so that ``node`` gains ``fields``."""
    if node.flow_style:
        close = node.end_mark.index - 1  # the closing brace
        sep = ", " if node.value else ""
        return close, close, sep + ", ".join(fields)
    last = node.value[-1][1] if node.value else None
    at = last.end_mark.index if last is not None else node.start_mark.index
    indent = " " * (node.value[0][0].start_mark.column if node.value else node.start_mark.column)
    return at, at, "".join(f"\n{indent}{f}" for f in fields)
