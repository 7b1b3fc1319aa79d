"""Fixed-lag track-level front of the streaming smoother.

The streaming counterpart of `fusion.smoother._prepass`: samples are held until they are
`lag` seconds behind the newest orientation sample of their track (or the track ends), then
released to the block engine corrected by the track-level solution of that moment
(`FixedLagTrackSolver`, window 2·lag: the released stretch has `lag` of data on both sides).
Re-solves happen at most every `lag` / `RELEASE_FRACTION` of new data. Memory: the held
samples (≤ lag + one release step) and the solver's window (≤ 2·lag), both bounded.

When `lag` covers the track, nothing is released before the track ends and the only solution
is `solve_track` on the whole track with the same inputs as the batch pass: the streaming rows
equal `AttitudeSmoother.fit`'s.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from .._samples import OrientationSamples, RateSamples, SpeedSamples
from ._config import SmootherConfig
from ._inputs import sort_merge
from ._prepass import (
    BRIDGE_MIN_GAP,
    BRIDGE_SOURCE,
    GATED_SIGMA,
    TrackSpan,
    consistent,
    implausible,
    model_list,
    pseudo_samples,
    testable_sources,
)
from ._track import MAX_GYRO_GAP, FixedLagTrackSolver, GyroModel, SourceModel

__all__ = ["RELEASE_FRACTION", "FixedLagFront"]

logger = logging.getLogger(__name__)

#: Re-solve (and release) once `lag` / RELEASE_FRACTION of new orientation data arrived: the
#: track-level cost is then ~RELEASE_FRACTION·2 times the batch pass's.
RELEASE_FRACTION = 4.0


class FixedLagFront:
    """Hold, correct and release samples to the engine (see the module docstring).

    Parameters
    ----------
    config : SmootherConfig
    gyro : GyroModel
    lag : float
        Release lag (s) behind the newest orientation sample.
    release : callable
        ``release(orientations, sigmas, gated, rates, spans=(), breaks=None)``: hands the
        corrected samples to the engine.
    slack : float
        The stream's `arrival_slack` (a track ends once the newest sample, less it, is
        `max_gap` past its last orientation sample).
    """

    def __init__(
        self,
        config: SmootherConfig,
        gyro: GyroModel,
        lag: float,
        release: Callable[..., None],
        slack: float = 0.0,
    ) -> None:
        self.config = config
        self.slack = slack
        self.gyro = gyro
        self.lag = lag
        self.release = release
        self.names, self.models = model_list(config.source_models)
        self.information = np.array([m.sigma for m in self.models]) ** -2.0  # of one sample
        self.robust = "gate" if config.robust else None
        self.min_gap = min(BRIDGE_MIN_GAP, 0.5 * config.overlap)
        # Held orientation samples (unique by (t, source)) and gyro, sorted.
        self.ot = np.empty(0)
        self.oq = np.empty((0, 4))
        self.os = np.empty(0, dtype=np.int64)
        self.gt = np.empty(0)
        self.gw = np.empty((0, 3))
        # held forward speed (for the solver's levelling fit only, never released)
        self.st = np.empty(0)
        self.sv = np.empty(0)
        self.newest = -math.inf
        self.solver: FixedLagTrackSolver | None = None
        self.in_track = False
        self.declared = config.declared_sources
        self.track_start = math.nan
        self.pushed_o = 0  # held samples already given to the solver (prefix of ot)
        self.n_pushed = 0  # samples given to the solver in this track, in total
        # (times, first solver index, source indices) blocks of the samples given to the solver
        self.window: list[tuple[np.ndarray, int, np.ndarray]] = []
        self.pushed_g_until = -math.inf
        self.frontier = -math.inf  # everything at or before it has been released
        self.last_solve = -math.inf

    # -- input -------------------------------------------------------------------------------
    def push(
        self,
        orientations: list[OrientationSamples],
        rates: list[RateSamples],
        speed: SpeedSamples | None = None,
    ) -> None:
        if speed is not None and len(speed):
            # kept sorted; pushed to the solver with the gyro (`_feed`)
            st = np.concatenate([self.st, speed.times])
            order = np.argsort(st, kind="stable")
            self.st, self.sv = st[order], np.concatenate([self.sv, speed.speed])[order]
        parts = [(o.times, o.rotations.as_quat(), o.source) for o in orientations if len(o)]
        if parts:
            t = np.concatenate([p[0] for p in parts])
            q = np.concatenate([p[1] for p in parts])
            s = np.concatenate([np.full(p[0].size, self.names.index(p[2])) for p in parts])
            late = t <= self.frontier
            if late.any():
                # Older than what was released: the engine counts them as late.
                self._release_raw(t[late], q[late], s[late])
                t, q, s = t[~late], q[~late], s[~late]
            self.newest = max(self.newest, float(t.max(initial=-math.inf)))
            held_t, held_q, held_s = (
                self.ot[self.pushed_o :],
                self.oq[self.pushed_o :],
                self.os[self.pushed_o :],
            )
            mt, mq, ms, _, _ = sort_merge(
                np.concatenate([held_t, t]),
                np.concatenate([held_q, q]),
                np.concatenate([held_s, s]),
                np.zeros(held_t.size + t.size, np.int64),
                True,
            )
            self.ot = np.concatenate([self.ot[: self.pushed_o], mt])
            self.oq = np.concatenate([self.oq[: self.pushed_o], mq])
            self.os = np.concatenate([self.os[: self.pushed_o], ms])
        gparts = [(r.times, r.rates) for r in rates if len(r)]
        if gparts:
            t = np.concatenate([p[0] for p in gparts])
            w = np.concatenate([p[1] for p in gparts])
            self.newest = max(self.newest, float(t.max()))
            gt, gw, _, _, _ = sort_merge(
                np.concatenate([self.gt, t]),
                np.concatenate([self.gw, w]),
                np.zeros(self.gt.size + t.size, np.int64),
                np.zeros(self.gt.size + t.size, np.int64),
                False,
            )
            self.gt, self.gw = gt, gw

    @property
    def held_from(self) -> float:
        """Time of the oldest sample held back (inf if none)."""
        a = float(self.ot[0]) if self.ot.size else math.inf
        b = float(self.gt[0]) if self.gt.size else math.inf
        return min(a, b)

    # -- processing ----------------------------------------------------------------------------
    def advance(self, final: bool) -> None:
        """Release everything the data so far allow (all of it if `final`)."""
        cfg = self.config
        while self.ot.size:
            if not self.in_track:
                self._start_track()
            gaps = np.flatnonzero(np.diff(self.ot) > cfg.max_gap)
            if gaps.size:
                end, closed = float(self.ot[gaps[0]]), True
            else:
                end = float(self.ot[-1])
                closed = final or self.newest - self.slack >= end + cfg.max_gap
            if closed:
                target = end
            else:
                target = end - self.lag
                if target - max(self.last_solve, self.frontier) < self.lag / RELEASE_FRACTION:
                    return
                if target <= self.track_start:
                    return
            self._solve_and_release(end, target, closed)
            if not closed:
                return

    def _start_track(self) -> None:
        self.track_start = float(self.ot[0])
        self.in_track = True
        self.solver = None  # created at the first solve (`_first_solution`)
        self.pushed_o = 0
        self.n_pushed = 0
        self.window = []
        self.pushed_g_until = self.track_start - MAX_GYRO_GAP
        # Gyro before the track (less the margin the batch pass also uses) is outside it.
        k = int(np.searchsorted(self.gt, self.pushed_g_until, side="left"))
        if k:
            self.release([], [], [], [RateSamples(self.gt[:k], self.gw[:k], "gyro")])
            self.gt, self.gw = self.gt[k:], self.gw[k:]
        k = int(np.searchsorted(self.st, self.track_start, side="left"))
        self.st, self.sv = self.st[k:], self.sv[k:]  # before the track: no node uses them

    def _new_solver(self, models, names) -> FixedLagTrackSolver:
        return FixedLagTrackSolver(
            models, self.gyro, lag=2.0 * self.lag, robust=self.robust, source_names=names,
            speed_noise=self.config.speed_noise,
        )  # fmt: skip

    def _feed(self, solver: FixedLagTrackSolver, o_from: int, o_to: int, g_after: float, g_hi: int):
        """Push held orientation samples [o_from, o_to) and gyro after `g_after` up to g_hi."""
        if o_to > o_from:
            solver.push(
                orientation_times=self.ot[o_from:o_to], orientation_quats=self.oq[o_from:o_to],
                orientation_source=self.os[o_from:o_to],
            )  # fmt: skip
        g_lo = int(np.searchsorted(self.gt, g_after, side="right"))
        if g_hi > g_lo:
            solver.push(gyro_times=self.gt[g_lo:g_hi], gyro_rates=self.gw[g_lo:g_hi])
        # speed over the same stretch of time as that gyro
        upto = float(self.gt[g_hi - 1]) if g_hi > g_lo else g_after
        s_lo = int(np.searchsorted(self.st, g_after, side="right"))
        s_hi = int(np.searchsorted(self.st, upto, side="right"))
        if s_hi > s_lo:
            solver.push(speed_times=self.st[s_lo:s_hi], speed=self.sv[s_lo:s_hi])

    def _first_solution(self, n_track: int, g_hi: int):
        """The track's first solve: like the batch pass, default-drifting sources that agree
        with an absolute source as white noise are taken as absolute for this track."""
        testable = testable_sources(self.os[:n_track], self.models, self.names, self.declared)
        if testable:
            trial = [
                SourceModel(m.sigma) if k in testable else m for k, m in enumerate(self.models)
            ]
            solver = self._new_solver(trial, self.names)
            self._feed(solver, 0, n_track, self.track_start - MAX_GYRO_GAP, g_hi)
            try:
                sol = solver.solution()
            except ValueError:
                sol = None
            if sol is not None and consistent(sol, self.os[:n_track], testable):
                self.solver = solver
                return sol
        self.solver = self._new_solver(self.models, self.names)
        self._feed(self.solver, 0, n_track, self.track_start - MAX_GYRO_GAP, g_hi)
        return self.solver.solution()

    def _solve_and_release(self, end: float, target: float, closed: bool) -> None:
        # Give the solver the track's samples up to `end` and the gyro up to end + margin.
        n_track = int(np.searchsorted(self.ot, end, side="right"))
        g_hi = int(np.searchsorted(self.gt, end + MAX_GYRO_GAP, side="right"))
        first = self.solver is None
        if n_track > self.pushed_o:
            self.window.append(
                (
                    self.ot[self.pushed_o : n_track].copy(),
                    self.n_pushed,
                    self.os[self.pushed_o : n_track].copy(),
                )
            )
            self.n_pushed += n_track - self.pushed_o
        try:
            if first:
                sol = self._first_solution(n_track, g_hi)
            else:
                self._feed(self.solver, self.pushed_o, n_track, self.pushed_g_until, g_hi)
                sol = self.solver.solution()
        except ValueError as exc:
            logger.warning(
                "Track-level model not solved up to %.3f (%s): released without it", end, exc
            )
            sol = None
        self.pushed_o = n_track
        if g_hi:
            self.pushed_g_until = max(self.pushed_g_until, float(self.gt[g_hi - 1]))
        # speed up to there is in the solver: not held twice (memory stays bounded)
        k = int(np.searchsorted(self.st, self.pushed_g_until, side="right"))
        self.st, self.sv = self.st[k:], self.sv[k:]
        if sol is not None:
            problem = implausible(sol, self.gyro)
            if problem:
                logger.warning("Track-level solution up to %.3f rejected (%s)", end, problem)
                sol = None
        self.last_solve = target
        self._release_corrected(sol, target, closed, end)

    def _release_corrected(self, sol, target: float, closed: bool, end: float) -> None:
        lo = self.frontier
        n_rel = int(np.searchsorted(self.ot, target, side="right"))
        t, q, s = self.ot[:n_rel], self.oq[:n_rel].copy(), self.os[:n_rel]
        sig = np.array([m.sigma for m in self.models])[s]
        gated = np.zeros(n_rel, dtype=bool)
        g_rel = int(np.searchsorted(self.gt, target if not closed else end, side="right"))
        gt, gw = self.gt[:g_rel], self.gw[:g_rel].copy()
        spans, breaks = [], []
        bridge = None
        if sol is not None:
            n_win = sol.inlier.size  # the window's samples: the last n_win given to the solver
            first = self.n_pushed - n_win
            idx = self._solver_index(t)  # solver index of each released sample
            inl = sol.inlier[np.clip(idx - first, 0, n_win - 1)]
            gated = ~inl
            sig[gated] = GATED_SIGMA
            for d in sol.drifting:
                m = s == d
                if m.any():
                    q[m] = sol.correct_orientation(t[m], q[m], d)
            inside = (gt >= sol.start) & (gt <= sol.end)
            gw[inside] = sol.correct_gyro(gt[inside], gw[inside])
            win_t = np.concatenate([w[0] for w in self.window])[-n_win:]
            win_s = np.concatenate([w[2] for w in self.window])[-n_win:]
            by_time = np.argsort(win_t, kind="stable")
            info = (sol.inlier * self.information[win_s])[by_time]
            tp, qp, sp, breaks, _ = pseudo_samples(
                sol, win_t[by_time], info, self.min_gap, lo, target
            )
            if tp.size:
                bridge = (tp, qp, sp)
            spans.append(TrackSpan(max(lo, sol.start), target if not closed else end, sol))
        orientations, sigmas, gated_list = [], [], []
        for k, name in enumerate(self.names):
            m = s == k
            if m.any():
                orientations.append(OrientationSamples(t[m], Rotation.from_quat(q[m]), name))
                sigmas.append(sig[m])
                gated_list.append(gated[m])
        if bridge is not None:
            orientations.append(
                OrientationSamples(bridge[0], Rotation.from_quat(bridge[1]), BRIDGE_SOURCE)
            )
            sigmas.append(bridge[2])
            gated_list.append(np.zeros(bridge[0].size, dtype=bool))
        rates = [RateSamples(gt, gw, "gyro")] if gt.size else []
        self.frontier = target if not closed else end
        self.release(
            orientations, sigmas, gated_list, rates, spans, np.array(breaks).reshape(-1, 2)
        )
        self.ot, self.oq, self.os = self.ot[n_rel:], self.oq[n_rel:], self.os[n_rel:]
        self.pushed_o -= n_rel
        self.gt, self.gw = self.gt[g_rel:], self.gw[g_rel:]
        self._trim_window(sol)
        if closed:
            self.solver = None
            self.in_track = False

    def _solver_index(self, t: np.ndarray) -> np.ndarray:
        """Solver index of held samples given to the solver (the first len(t) held ones)."""
        # The released samples are the oldest held ones; the held prefix was given to the
        # solver in order, right after the n_pushed − pushed_o samples released before.
        return self.n_pushed - self.pushed_o + np.arange(t.size)

    def _trim_window(self, sol) -> None:
        """Drop window times older than the solver can still hold (2·lag + one step)."""
        if sol is None or not self.window:
            return
        horizon = self.window[-1][0][-1] - (2.0 * self.lag + 2.0 * self.lag / RELEASE_FRACTION)
        while len(self.window) > 1 and self.window[0][0][-1] < horizon:
            self.window.pop(0)

    def _release_raw(self, t: np.ndarray, q: np.ndarray, s: np.ndarray) -> None:
        orientations = []
        sigmas = []
        for k, name in enumerate(self.names):
            m = s == k
            if m.any():
                orientations.append(OrientationSamples(t[m], Rotation.from_quat(q[m]), name))
                sigmas.append(np.full(int(m.sum()), self.models[k].sigma))
        self.release(orientations, sigmas, [np.zeros(len(o), bool) for o in orientations], [])
