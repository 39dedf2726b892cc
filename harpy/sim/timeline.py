"""What a reader marks on a walk, read off its trajectory arrays and summary alone: the
steps, the DS phases, the push and the fall; and the playback clock of the replay and the
video, which shows every DS slowed so that the thruster's action is seen.

Any plant whose walk records the trajectory arrays (``WalkLog.arrays``) and the summary
(``harpy.sim.walk.summarise``) gets the same marks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harpy.sim.records import PHASE_DS

# A DS phase lasts 10 ms: played at least this long (s of playback) it can be followed.
DS_PLAYBACK = 0.3
# A fall is held this long at the end of the playback (s), its reason on screen.
FALL_HOLD = 1.0
# An impulsive push acts at one sample; it is marked this long (s of simulated time).
IMPULSE_MARK = 0.15


@dataclass(frozen=True)
class PushMark:
    """The push of a walk: from ``start`` to ``end`` (s), along ``direction`` (unit world
    x, z), described by ``label``; an impulse (``instant``) acts at ``start`` alone and is
    marked until ``end``."""

    start: float
    end: float
    direction: tuple[float, float]
    label: str
    instant: bool

    def active(self, t: np.ndarray) -> np.ndarray:
        return (self.start <= t) & (t < self.end)


@dataclass(frozen=True)
class FallMark:
    t: float        # s, the last sample
    step: int
    reason: str

    @property
    def label(self) -> str:
        return f"fell in step {self.step}: {self.reason}"


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) sample indices of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _push_mark(trajectory: dict[str, np.ndarray], summary: dict) -> PushMark | None:
    """When the walk's push acted, found as ``PushDisturbance`` finds it: the first SS
    sample at or after ``at``, or of step ``step`` at or past phase ``phase``."""
    push = summary["options"]["push"]
    if push is None:
        return None
    t, phase, step, s = (trajectory[k] for k in ("t", "phase", "step", "s"))
    ss = phase != PHASE_DS
    if push["at"] is not None:
        candidates = np.flatnonzero(ss & (t >= push["at"]))
    else:
        candidates = np.flatnonzero(ss & (step == push["step"]) & (s >= push["phase"]))
    if not len(candidates):
        return None  # the walk ended before the push
    start = float(t[candidates[0]])
    impulse = push["kind"] == "impulse"
    angle = math.radians(push["angle"])
    unit = "N s" if impulse else f"N for {push['duration']:g} s"
    return PushMark(start=start, end=start + (IMPULSE_MARK if impulse else push["duration"]),
                    direction=(math.cos(angle), math.sin(angle)),
                    label=f"push {push['magnitude']:g} {unit} at {push['angle']:g} deg",
                    instant=impulse)


@dataclass(frozen=True)
class Timeline:
    """The marks of a walk (times in s of simulated time)."""

    t: np.ndarray                           # the samples' times
    period: float                           # the control period
    step_starts: tuple[tuple[int, float], ...]      # (step index, first sample time)
    ds: tuple[tuple[float, float], ...]     # (start, end) of every DS phase
    push: PushMark | None
    fall: FallMark | None

    @classmethod
    def of(cls, trajectory: dict[str, np.ndarray], summary: dict) -> Timeline:
        t, step = trajectory["t"], trajectory["step"]
        gaps = np.diff(t)
        period = float(np.median(gaps)) if len(gaps) else 0.0
        starts = np.flatnonzero(np.diff(step, prepend=-1) != 0)
        ds = tuple((float(t[a]), float(t[b]) + period)
                   for a, b in runs(trajectory["phase"] == PHASE_DS))
        fall = (FallMark(float(t[-1]), summary["fall_step"], summary["fall_reason"])
                if summary["fell"] else None)
        return cls(t=t, period=period,
                   step_starts=tuple((int(step[i]), float(t[i])) for i in starts),
                   ds=ds, push=_push_mark(trajectory, summary), fall=fall)

    @property
    def end(self) -> float:
        return float(self.t[-1]) + self.period

    def playback(self, fps: float) -> Playback:
        """Frames at ``fps`` per second of playback: SS in real time, each DS stretched to
        at least DS_PLAYBACK, a fall held FALL_HOLD at the end."""
        sim, play, slow = [float(self.t[0])], [0.0], []

        def segment(until: float, playback: float) -> None:
            span = until - sim[-1]
            if playback > 0.0:
                slow.append(playback / span if span > 0 else math.inf)
                sim.append(until)
                play.append(play[-1] + playback)

        for start, end in self.ds:
            segment(start, start - sim[-1])
            segment(end, max(end - start, DS_PLAYBACK))
        segment(self.end, self.end - sim[-1])
        if self.fall is not None:
            segment(self.end, FALL_HOLD)
        if not slow:  # a walk of one sample: one frame of it
            segment(self.end, 1.0 / fps)
        count = max(1, round(play[-1] * fps))
        times = np.arange(count) / fps
        which = np.clip(np.searchsorted(play, times, side="right") - 1, 0, len(slow) - 1)
        sim_times = np.interp(times, play, sim)
        samples = np.clip(np.searchsorted(self.t, sim_times, side="right") - 1, 0,
                          len(self.t) - 1)
        return Playback(fps=fps, t=sim_times, sample=samples,
                        slowdown=np.asarray(slow)[which], duration=count / fps)


@dataclass(frozen=True)
class Playback:
    """The frames of a replay: frame k is shown at k / fps s of playback (at speed 1) and
    shows the walk at simulated time ``t[k]``, that is its sample ``sample[k]``."""

    fps: float
    t: np.ndarray          # (frames,) s of simulated time
    sample: np.ndarray     # (frames,) index of the sample shown
    slowdown: np.ndarray   # (frames,) playback time over simulated time: 1 in SS, inf held
    duration: float        # s of playback, frames / fps

    def __len__(self) -> int:
        return len(self.t)
