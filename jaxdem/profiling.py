"""Where a compiled step spends its time: XLA:CPU's per-thunk trace attributed to jaxdem's stages.

``profile_stages(compiled, args, steps)`` calls ``compiled(*args)`` under ``jax.profiler.trace``
(the perfetto trace, with one event per executed thunk: a fusion, a scatter, a sort, a dot),
reads the compiled module's own source tables (the ``FileNames``, ``FunctionNames``,
``FileLocations`` and ``StackFrames`` sections of ``compiled.as_text()``, which name for every
instruction the Python call stack that emitted it) and adds each thunk's time to the chain of
jaxdem functions that made it, outermost first: ``step / contact_forces / pair_forces``.

What the figures are: thread time, the sum of the thunks' durations divided by ``steps``. XLA:CPU
runs independent thunks on both cores at once, so the stages' sum exceeds the wall time per step
(``thread_us_per_step`` against ``wall_us_per_step``); a stage's share of the thread time is
what shortening it can save at most. Control-flow thunks (``conditional``, ``while``, ``call``)
are containers whose nested thunks are traced on their own; they are counted apart
(``container_us_per_step``), not in any stage. A thunk whose instruction has no jaxdem frame
(layout copies, parameter plumbing) is counted under ``"(no jaxdem frame)"``.

Reference: the HLO text format's stack-frame tables, ``xla/service/hlo.proto``
(``StackFrameIndexProto``: a frame is a file location and a parent frame id). In the text the tables
are numbered from 1 and a frame's ``parent_frame_id`` is its parent's number plus one (1: no parent):
frame 2 ``engine.step`` has parent id 2, its caller frame 1.
"""
from __future__ import annotations

import collections
import gzip
import json
import re
import tempfile
import time
from pathlib import Path

import jax

from .errors import ConfigError

#: HLO opcodes whose thunks contain other traced thunks (not attributed, see the module docstring)
CONTAINERS = ("conditional", "while", "call")
NO_FRAME = "(no jaxdem frame)"


def _section(text: str, name: str) -> list[str]:
    m = re.search(rf"^{name}\n(.*?)(?:\n\n|\Z)", text, re.S | re.M)
    return m.group(1).splitlines() if m else []


def hlo_call_stacks(text: str, package: str = "jaxdem") -> dict:
    """``{instruction name: (opcode, ((file, function, line), ...))}`` for every instruction of the
    HLO module ``text`` (``compiled.as_text()``); the frames outermost first, only those in a file
    under a ``package`` directory (paths relative to it, e.g. ``device/separator.py``).
    A fusion's frames are those of the instruction itself (its root's source)."""
    files = {int(ln.split()[0]): ln.split('"')[1] for ln in _section(text, "FileNames")}
    funcs = {int(ln.split()[0]): ln.split('"')[1] for ln in _section(text, "FunctionNames")}
    locs = {}
    for ln in _section(text, "FileLocations"):
        f = re.search(r"file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", ln)
        locs[int(ln.split()[0])] = (files[int(f.group(1))], funcs[int(f.group(2))], int(f.group(3)))
    frames = {}
    for ln in _section(text, "StackFrames"):
        f = re.search(r"file_location_id=(\d+) parent_frame_id=(\d+)", ln)
        frames[int(ln.split()[0])] = (int(f.group(1)), int(f.group(2)))
    marker = f"/{package}/"

    def chain(fid: int) -> tuple:
        out = []
        while fid in frames and len(out) < 64:
            loc, parent = frames[fid]
            path, fn, line = locs[loc]
            if marker in path:
                out.append((path.rsplit(marker, 1)[1], fn, line))
            fid = parent - 1  # as printed, a frame's parent is its own table id plus one (0: none)
        return tuple(reversed(out))

    stacks = {}
    for ln in text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = ", ln)
        if not m:
            continue
        sf = re.search(r"stack_frame_id=(\d+)", ln)
        stacks[m.group(1)] = (_opcode(ln, m.end()), chain(int(sf.group(1))) if sf else ())
    return stacks


def _opcode(line: str, at: int) -> str:
    """The opcode of an HLO instruction line whose result type starts at ``at``: the type is one
    token, or a parenthesised tuple (skipped by depth: a regex would backtrack on the long tuple
    types of loop states)."""
    if line.startswith("(", at):
        depth = 0
        for k in range(at, len(line)):
            depth += {"(": 1, ")": -1}.get(line[k], 0)
            if depth == 0:
                at = k + 1
                break
    else:
        at = line.find(" ", at)
    rest = line[at:].lstrip()
    return rest[:rest.find("(")] if "(" in rest else rest.split(" ", 1)[0]


def trace_thunks(log_dir: str | Path) -> dict:
    """``{thunk name: (total us, calls)}`` of the complete events in the newest perfetto trace
    under ``log_dir`` (``jax.profiler.trace(..., create_perfetto_trace=True)``)."""
    paths = sorted(Path(log_dir).glob("**/*.trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not paths:
        raise ConfigError(f"log_dir: no perfetto trace (*.trace.json.gz) under {log_dir}")
    tot, cnt = collections.Counter(), collections.Counter()
    for e in json.load(gzip.open(paths[-1]))["traceEvents"]:
        if e.get("ph") == "X":
            tot[e["name"]] += float(e["dur"])
            cnt[e["name"]] += 1
    return {k: (tot[k], cnt[k]) for k in tot}


def stage_name(frames: tuple, depth: int, skip: int = 1, below: str | None = None) -> str:
    """The chain of function names ``frames[skip:skip + depth]`` joined by " / " (``skip`` drops
    the step function itself; lambdas are left out); ``NO_FRAME`` for an empty chain, the step's
    own name when the instruction sits in the step function directly. ``below``: the names after
    the first frame of the function so named instead (``skip`` unused; a rollout's chain is
    ``rollout / one_segment / step / ...``), and for an instruction outside it its own chain with
    repeats in a row merged (the transposed operations of a reverse pass)."""
    if not frames:
        return NO_FRAME
    # a lambda or a local helper names no stage of its own: it is shown under its enclosing function
    names = [fn.split(".<locals>.")[-1] for _, fn, _ in frames if not fn.endswith("<lambda>")]
    if not names:  # lambdas only: the innermost one's enclosing function
        return frames[-1][1].split(".<locals>.")[0]
    if below is not None:
        if below in names:
            return " / ".join(names[names.index(below) + 1:][:depth]) or below
        merged = [nm for k, nm in enumerate(names) if k == 0 or nm != names[k - 1]]
        return " / ".join(merged[:depth])
    return " / ".join(names[skip:skip + depth]) or names[0]


def attribute(stacks: dict, thunks: dict, steps: int, depth: int = 3, skip: int = 1, top: int = 40,
              below: str | None = None) -> dict:
    """Thread us per step of each stage (``stage_name`` at ``depth``), of the containers and of
    thunks not in the module (the runtime's own events are not counted), from ``hlo_call_stacks``
    and ``trace_thunks``; and the ``top`` thunks by time, each with its opcode, stage, innermost
    jaxdem source line and calls."""
    stages = collections.Counter()
    container = 0.0
    rows = []
    for name, (us, calls) in thunks.items():
        if name not in stacks:
            continue
        opcode, frames = stacks[name]
        if opcode in CONTAINERS:
            container += us
            continue
        stage = stage_name(frames, depth, skip, below)
        stages[stage] += us
        where = f"{frames[-1][0]}:{frames[-1][2]}" if frames else ""
        rows.append({"thunk": name, "opcode": opcode, "stage": stage, "source": where, "calls": int(calls),
                     "us_per_step": us / steps})
    rows.sort(key=lambda r: -r["us_per_step"])
    return {"stages": {k: v / steps for k, v in stages.most_common()}, "container_us_per_step": container / steps,
            "thunks": rows[:top]}


def profile_stages(compiled, args: tuple, steps: int, depth: int = 3, skip: int = 1, repeats: int = 3,
                   package: str = "jaxdem", top: int = 40, below: str | None = None) -> dict:
    """Profile of ``compiled(*args)`` (a compiled program of ``steps`` steps, e.g. a jitted scan
    ``.lower(...).compile()``): called once untraced, its wall time the best of ``repeats`` calls,
    then once traced and attributed (``attribute``; frames of ``package``'s files; the ``top`` thunks;
    ``below``, ``skip``: ``stage_name``). Returns strict-JSON-ready
    ``{"wall_us_per_step", "thread_us_per_step", "container_us_per_step", "stages": {stage: us},
    "depth", "steps"}``, stages in decreasing order."""
    if steps <= 0:
        raise ConfigError(f"steps: must be > 0, got {steps}")
    jax.block_until_ready(compiled(*args))
    wall = float("inf")
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        wall = min(wall, time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as log_dir:
        with jax.profiler.trace(log_dir, create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        thunks = trace_thunks(log_dir)
    res = attribute(hlo_call_stacks(compiled.as_text(), package), thunks, steps, depth, skip, top, below)
    return {"steps": int(steps), "depth": int(depth), "wall_us_per_step": 1e6 * wall / steps,
            "thread_us_per_step": float(sum(res["stages"].values())), **res}


def coarse(stages: dict, depth: int) -> dict:
    """``stages`` (``attribute``'s, at a larger depth) summed at ``depth`` levels, in decreasing order."""
    out = collections.Counter()
    for k, v in stages.items():
        out[" / ".join(k.split(" / ")[:depth])] += v
    return dict(out.most_common())
