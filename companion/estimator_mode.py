"""The estimator's mode: the full search while the worker keeps up, tracking when it falls behind.

- `search`: the estimator's own full search (the physics one: its coarse grid, `n_starts`
  Levenberg–Marquardt runs, the restart policies near walls; `models.physics.ml_starts`).
- `track`: Levenberg–Marquardt from the last accepted estimate only
  (`MaximumLikelihoodLocalizer.fit(initial_m=)`): one start, no grid, no restarts. Offered
  only while the published fix is healthy and the estimate is recent
  (`LocalizerTask._track_start`); otherwise the window is searched, whatever the mode.

Behind: a window's answer came more than one period after its audio ended (the next window
was already complete and waiting), or a window was skipped as late. Then tracking. Caught up:
`CAUGHT_UP_WINDOWS` tracked answers in a row, each within `CAUGHT_UP_FRACTION` of a period of
its audio's end. Then the full search again; a search that leaves the worker behind again
doubles the number of caught-up windows the next return needs (up to `MAX_CAUGHT_UP_WINDOWS`),
so a machine that cannot afford the search does not flip every few windows. A tracking fit
that fails its residual test (χ², `ml_estimator._refine`) or does not converge, or an answer
outside the room: the full search at once, from the next window.

Each switch is logged at WARNING (the demo's and the daemon's default levels show it), with
its reason; the estimates made in each mode are counted (`LocalizerStats.modes`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

log = logging.getLogger("rotorloc.localizer")
SEARCH, TRACK = "search", "track"
CAUGHT_UP_FRACTION = 0.5  # a tracked answer within half a period of its audio's end: keeping up
CAUGHT_UP_WINDOWS = 3  # that many in a row before the full search is tried again
MAX_CAUGHT_UP_WINDOWS = 48  # the longest wait (≈ 17 s of 0.34 s windows) between two tries


@dataclass
class EstimatorMode:
    """Which mode the next window is estimated in, from how late the last answers came."""

    mode: str = SEARCH
    switches: int = 0
    caught_up_needed: int = CAUGHT_UP_WINDOWS
    _caught_up: int = 0  # tracked answers in a row that kept up
    _tried_search: bool = False  # back in search after tracking: not yet shown to keep up

    def answered(self, mode: str, lag_s: float, period_s: float, ok: bool) -> None:
        """One window answered in `mode`, `lag_s` after its audio ended (s), accepted or not."""
        if mode == TRACK and not ok:
            self._switch(SEARCH, "tracking lost the fix (its residual test or convergence failed)")
            return
        if lag_s > period_s:
            if mode == SEARCH and self._tried_search:  # the search still does not fit: wait longer
                self.caught_up_needed = min(2 * self.caught_up_needed, MAX_CAUGHT_UP_WINDOWS)
            self._tried_search = False
            self._caught_up = 0
            late = f"an answer {lag_s:.2f} s after its window's end (period {period_s:.2f} s)"
            self._switch(TRACK, f"the estimator is behind: {late}")
            return
        if mode == SEARCH:
            if self._tried_search:  # the search fits again: the next fall needs the base count
                self.caught_up_needed, self._tried_search = CAUGHT_UP_WINDOWS, False
            return
        self._caught_up = self._caught_up + 1 if lag_s <= CAUGHT_UP_FRACTION * period_s else 0
        if self._caught_up >= self.caught_up_needed:
            self._caught_up, self._tried_search = 0, True
            self._switch(SEARCH, f"caught up: {self.caught_up_needed} tracked answers within half a period")

    def skipped_late(self) -> None:
        """A window was skipped because a newer one was already complete: behind."""
        self._caught_up = 0
        self._switch(TRACK, "the estimator is behind: windows skipped as late")

    def _switch(self, mode: str, why: str) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.switches += 1
        log.warning("estimator mode %s: %s", mode, why)
