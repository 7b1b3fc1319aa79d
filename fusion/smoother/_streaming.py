"""`StreamingSmoother`: push samples as they arrive, receive final rows on a fixed grid."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .._samples import OrientationSamples, RateSamples, SpeedSamples
from ._blend import evaluate_track, track_sigma
from ._config import positive
from ._engine import Engine
from ._fixed_lag import RELEASE_FRACTION, FixedLagFront
from ._inputs import normalise_inputs, normalise_speed
from ._prepass import TrackSpan, gyro_model_for
from ._result import OUTPUT_DTYPE, apply_slow_states, slow_sigma, table

if TYPE_CHECKING:
    from ._smoother import AttitudeSmoother


__all__ = ["StreamingSmoother"]


class StreamingSmoother:
    """Push samples as they arrive; receive final estimates on a fixed output grid.

    Estimates on the grid ``m·output_step`` become final once the block after theirs is
    solved, i.e. about one `window` after their time (latency ≤ window + arrival_slack, plus
    `lag` with the track-level model). Memory is bounded by one window of samples and two
    blocks (plus 2·lag of samples for the track-level model).

    Without `lag` the numbers equal ``AttitudeSmoother(..., track_level=False).fit`` on the
    same data evaluated on the same grid (per-block bias, no track-level model). With `lag`
    the track-level model runs fixed-lag (`fusion.smoother._fixed_lag`): samples are released
    to the blocks `lag` seconds behind the newest orientation sample, corrected by a
    track-level solution over the last 2·lag; when `lag` covers a track the numbers equal
    `AttitudeSmoother.fit`.

    Parameters
    ----------
    smoother : AttitudeSmoother
        The configuration.
    output_step : float
        Output grid spacing (s).
    arrival_slack : float
        How long (s) after a block's end to wait for late samples of slower sources before
        solving it. Samples older than the solved frontier are excluded and counted in
        ``report["late"]``.
    lag : float, optional
        Fixed lag (s) of the track-level model (needs ``track_level`` and a gyro); None
        (default): no track-level model in streaming.
    """

    def __init__(
        self,
        smoother: AttitudeSmoother,
        output_step: float = 0.01,
        arrival_slack: float = 0.0,
        lag: float | None = None,
    ) -> None:
        self.config = smoother.config
        self.output_step = positive("output_step", output_step)
        slack = float(arrival_slack)
        if not math.isfinite(slack) or slack < 0:
            raise ValueError(f"Expected `arrival_slack` ≥ 0 and finite, got {arrival_slack!r}")
        self.arrival_slack = slack
        self._front: FixedLagFront | None = None
        self._spans: list[TrackSpan] = []
        #: Speed samples pushed without a fixed-lag track level (no levelling fit uses them).
        self.speed_unused = 0
        if lag is not None:
            lag = positive("lag", lag)
            if not self.config.track_level or self.config.smoothing is None:
                raise ValueError(
                    "Expected `lag` only with track_level=True and a smoothing λ or 'auto' "
                    f"(the track-level model runs fixed-lag), got lag = {lag}"
                )
            self._front = FixedLagFront(
                self.config, gyro_model_for(self.config), lag, self._release, slack
            )
        self.lag = lag
        self._engine = Engine(self.config, record_outliers=False, prepared=lag is not None)
        self._emitted = -math.inf  # grid index of the last emitted row

    @property
    def latency(self) -> float:
        """Upper bound (s) of an emitted row's lag behind the newest sample (plus one push):
        window + arrival_slack, with the track-level model + lag·(1 + 1/RELEASE_FRACTION)
        (samples are released in steps of lag / RELEASE_FRACTION)."""
        extra = 0.0 if self.lag is None else self.lag * (1.0 + 1.0 / RELEASE_FRACTION)
        return self.config.window + self.arrival_slack + extra

    @property
    def next_due(self) -> float:
        """Sample time whose arrival lets the next block be solved (−inf before any data).

        Block k of the current track covers [k·step, k·step + window]; it is solved once the
        newest sample, less `arrival_slack`, reaches its end. A live reader can batch its
        decoding until then.
        """
        eng = self._engine
        if eng.track is None:
            return -math.inf
        return eng.k * self.config.step + self.config.window + self.arrival_slack

    @property
    def report(self) -> dict:
        """Counts as in `SmootherResult.report` (so far), plus ``speed_unused`` when speed
        samples were pushed that no levelling fit uses (no `lag`)."""
        report = self._engine.report
        return {**report, "speed_unused": self.speed_unused} if self.speed_unused else report

    def push(
        self,
        orientations: OrientationSamples | Sequence[OrientationSamples] = (),
        rates: RateSamples | Sequence[RateSamples] | None = None,
        speed: SpeedSamples | None = None,
    ) -> np.ndarray:
        """Add samples; return the newly final rows (structured, `OUTPUT_DTYPE`).

        `speed` (forward speed, as `AttitudeSmoother.fit`'s) goes to the track level's
        levelling fit; without the track level it is not needed (counted in
        ``report["speed_unused"]``).
        """
        orientations, rates = normalise_inputs(orientations, rates, require_orientation=False)
        speed = normalise_speed(speed)
        eng = self._engine
        if speed is not None and self._front is None:
            self.speed_unused += len(speed)
        if self._front is None:
            eng.push(orientations, rates)
            eng.watermark = eng.newest - self.arrival_slack
        else:
            self._check_sources(orientations)
            self._front.push(orientations, rates, speed)
            self._front.advance(final=False)
            newest = max(self._front.newest, eng.newest)
            eng.watermark = min(newest - self.arrival_slack, self._front.held_from)
        eng.process()
        return self._emit()

    def finish(self) -> np.ndarray:
        """End of stream: solve the remaining blocks, return the last rows."""
        if self._front is not None:
            self._front.advance(final=True)
        self._engine.finish()
        return self._emit()

    def _check_sources(self, orientations: list[OrientationSamples]) -> None:
        for o in orientations:
            if o.source not in self.config.orientation_noise:
                raise ValueError(
                    f"Expected every orientation source to have a noise in "
                    f"`orientation_noise` (known: {sorted(self.config.orientation_noise)}), "
                    f"got source {o.source!r}"
                )

    def _release(self, orientations, sigmas, gated, rates, spans=(), breaks=None) -> None:
        """Corrected samples from the fixed-lag front into the engine."""
        self._spans.extend(spans)
        self._engine.push_corrected(orientations, sigmas, gated, rates, breaks)

    def _emit(self) -> np.ndarray:
        eng = self._engine
        rows = []
        for tr in list(eng.tracks):
            closed = not math.isnan(tr.t1)
            if tr.blocks:
                t_lo = tr.blocks[0].start
                if closed:
                    t_hi = tr.t1
                    m1 = math.floor(t_hi / self.output_step + 1e-9)
                else:
                    t_hi = eng.finished_until
                    m1 = math.ceil(t_hi / self.output_step - 1e-9) - 1
                m0 = max(math.ceil(t_lo / self.output_step - 1e-9), self._emitted + 1)
                if m1 >= m0:
                    t = np.arange(m0, m1 + 1) * self.output_step
                    t = t[(t >= t_lo) & (t < t_hi) | (closed & (t <= t_hi))]
                    if t.size:
                        q, w, a, b = evaluate_track(tr.blocks, t)
                        sig_r, sig_w = track_sigma(tr.blocks, t)
                        if self._spans:
                            fb = apply_slow_states(self._spans, t, q, w, a, b)
                            slow_sigma(self._spans, t, sig_r, sig_w, fb, self.config.gyro_noise)
                        rows.append(table(t, np.full(t.size, tr.index), q, w, a, b, sig_r, sig_w))
                    self._emitted = m1
                if not closed:
                    # Later rows (t ≥ t_hi) only need blocks reaching t_hi: bounded memory.
                    del tr.blocks[: sum(1 for b in tr.blocks if b.end < t_hi)]
            if closed:
                eng.tracks.remove(tr)
        if self._spans and math.isfinite(self._emitted):
            # Spans entirely before the emitted rows are no longer needed: bounded memory.
            done = self._emitted * self.output_step
            self._spans = [sp for sp in self._spans if sp.end >= done]
        return np.concatenate(rows) if rows else np.empty(0, dtype=OUTPUT_DTYPE)
