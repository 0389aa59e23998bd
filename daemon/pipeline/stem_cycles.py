"""Stem cycles in a plot's force trace: where each stem slips, its maximum and its release force.

Pure numpy on arrays in sample (time) order. Units: forces N, travel mm.

Why not peaks: the bar pushes one front stem at a time, and the trace is continuous while it does;
it jumps when that stem slips under the bar and the next one takes over. What the jump looks like
depends on the physics: a large drop (the closed form's saw-tooth, shallow bars), a drop of a few
percent (dense rows, deep bars), a jump *up* (the next stem, already bent by the chain, pushes harder
than the one that slipped), or a stem that snaps at a fold of its path before its tip reaches the bar.
The maximum of a cycle can be anywhere in it: at its end (saw-tooth), well before the slip (rounded
maxima of deep bars), or at its start (a dense row whose next stem is already past its maximum).
So the reader finds the slips as the discontinuities of the trace, in either direction, and reads
each cycle between two slips on its own:

- **Slip**: at every pair of consecutive samples, the step between a straight line fitted to the
  ``w`` samples before (0.2 s of travel, 4 ... 24 samples, counted at the bar's speed while it moves:
  a plot opens and ends with the bar standing still) and one fitted to the ``w`` samples
  after, both read half a sample from the pair. A smooth flank of any slope gives a step of the
  noise only; a slip gives its jump. Candidates are the local maxima of |step| (one within
  ``min_distance_fraction * s`` of travel) above ``max(slip_noise_factor * its sigma,
  slip_fraction * largest force)``. The release sample is the largest single-sample fall (or rise)
  next to it, and it must jump from that sample to the next by ``max(4.5 sqrt(2) noise,
  slip_fraction / 2 * largest force)`` beyond the local slope (``slip_fraction * largest force``
  where the noise term is below that half: next to no noise), and explain the 2w samples around
  it better than any kink by 25 noise^2: a kink (the chain closing, the bar starting, stopping or
  changing speed) makes the long lines step near it, not the samples. (A fold of a dense row's
  first stem falls and jumps back up within one sample: a jump of a third of its step.)
- **Noise**: every rule moves continuously with the noise level r (noise / largest force), none
  switches (`noise_weight`: 0 up to r = 0.75 %, 1 from 3 %, log-linear between; 0.02 N on any
  reference trace is below 0.75 %). With it the lines grow from 0.2 s (at most 24 samples) to 0.5 s
  (at most 80) to average the noise, and the clean trace's lines look too (a fold's or a dense
  row's short features; of a slip both find, the one a jump explains better); the one-sample jump
  asked for falls to none (4.5 sqrt(2) noise levels are more than most slips); the release is
  placed ever closer to the lines' own best pair (the largest one-sample jump near a slip is a
  noise sample's as often as not); the kink test is weighted in with one of curved sides (two
  quadratics with a jump against two joined anywhere without one: the bend of a rounded maximum or
  of the first stem's rise makes long lines step), its margin falling from 25 to 9 noise^2. A slip
  whose jump is below about 10 standard deviations of the lines' step may be lost
  (docs/processing.md, "Noise").
- **Stems that take over at the same force**: in dense rows the next stem can take over at the
  force the slipped one let go of, so the trace only bends there. Between two slips found about k
  spacings apart, k - 1 more are placed by the row's spacing: each at the largest step-or-kink
  score within 0.3 s of its place on the even subdivision (the stems' bases are s apart); where t
  is declared, no more than t less the slips found.
- **Noise's slips**: with noise the long lines confirm each slip (its step there above
  slip_noise_factor of its sigmas, asked with the noise weight), a slip releases a force above the
  slips' threshold (not the noise of a bar standing before the row), and of more slips than a
  declared t the t most significant are kept (the count is still flagged against t).
- **Release force**: the quadratic fit of the flank over ``flank_fraction * s`` of travel before the
  slip (not before the cycle's start), read half a sample past the last sample before it (what
  the closed form models: Fx when the stem goes under the bar; the closed-form reader's value).
  Where the flank falls into the slip (a maximum well before it: deep bars), ever faster as the
  tip slides to the bar, over a fifth of that.
- **Maximum**: a quadratic least-squares fit to the cap of the cycle's largest (5-sample mean)
  sample: the samples next to it within 2 % of the largest force (or 4 noise levels) of it, never
  across a slip, at most ``flank_fraction * s`` each side on a clean trace and up to the whole
  cycle with noise (`_cap_reach_mm`: a narrow cap of a noisy rounded maximum reads high); at a
  cycle's end it is read up to half a sample beyond (a maximum at the slip, as in the saw-tooth,
  then equals the release force, which floors it, with noise only beyond its own scatter).
- **Large falls spread over several samples** (a load cell's filter smears a drop into a steep
  flank): the closed-form reader's stems (a fall of 15 % within half a spacing) that no slip found
  here is near are added where that fall is steep, within w samples (the smooth decline after a
  rounded maximum falls 15 % within half a spacing too; w grows with the noise).
- The samples after the last slip are the end of the row (no stem: none slipped there).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
from stemflex.config.processing import PeakSettings
from stemflex.daemon.pipeline.peaks import (
    estimate_noise,
    find_stem_peaks,
    flank_value,
    reader_inputs,
    thin_by_travel,
)

STEP_SAMPLES = (4, 24)  # bounds of w, the samples of each one-sided line in the step statistic
SMOOTH_HALF = 2  # the largest sample of a cycle is located on a moving mean of 5 samples
CAP_FRACTION = 0.02  # the maximum is fitted to the samples within this fraction of the largest force
CAP_NOISE = 4.0  # or this many noise levels, whichever is more
CAP_SAMPLES = 7  # and to at least this many samples
RELEASE_SCATTER = 2.0  # with noise the release floors the maximum only beyond this many noise levels
FALLING_FLANK = 0.2  # a flank falling into the slip is fitted over this part of flank_fraction * s
FALLING_SAMPLES = 10  # and over at least this many samples
JUMP_NOISE = 4.5  # a slip jumps from one sample to the next by this many noise levels of the jump
JUMP_FRACTION = 0.5  # and by slip_fraction * largest, or this part of it where the noise is measurable
SLIP_GAIN = 25.0  # a slip explains its samples better than any kink by this many noise^2 (5 sigma)
GAP_REACH = 0.3  # a missed slip is looked for within this many spacings of its even place
RATE_SAMPLES = 16  # the bar's speed (travel per sample) is read over windows of this many samples
STEP_FRACTION = 0.2  # w spans this fraction of the spacing s of travel (within STEP_SAMPLES)
# Noise: the rules move continuously from those of a clean trace to those of a noisy one as the
# noise level relative to the largest force, r, grows from QUIET to NOISY (log-linear in r between:
# `noise_weight`). A noisy trace's lines span NOISY_STEP (this fraction of s, at most this many
# samples), its slips are not asked to jump from one sample to the next (4.5 noise levels of a jump
# are more than most slips), a slip has to explain its samples better than a kink by NOISY_GAIN
# noise^2 and a large fall is a stem however steep.
QUIET = 0.0075
NOISY = 0.03
NOISY_STEP = (0.5, 80)
NOISY_GAIN = 9.0


def noise_weight(noise_n: float, largest_n: float) -> float:
    """0 for a trace whose noise is at most QUIET of its largest force, 1 from NOISY on, log-linear in
    between: every rule that depends on the noise level moves with it, none switches."""
    if not (np.isfinite(noise_n) and largest_n > 0) or noise_n <= QUIET * largest_n:
        return 0.0
    return float(min(1.0, np.log(noise_n / (QUIET * largest_n)) / np.log(NOISY / QUIET)))


def _blend(quiet: float, noisy: float, weight: float) -> float:
    return quiet + weight * (noisy - quiet)


def travel_per_sample(x_mm: np.ndarray) -> float:
    """Forward travel (mm) per sample while the bar moves: the median over the windows of
    RATE_SAMPLES samples that moved at all. Not the plot's travel over all its samples: a plot
    opens and ends with the bar standing still (often as long as it moves), which would halve the
    figure; the window spans several of the encoder's steps (0.254 mm, more than a sample's travel).
    inf when the bar never moved."""
    top = np.maximum.accumulate(np.asarray(x_mm, dtype=float))
    k = min(RATE_SAMPLES, top.size - 1)
    if k < 1:
        return np.inf
    moved = (top[k:] - top[:-k]) / k
    moved = moved[moved > 0]
    return float(np.median(moved)) if moved.size else np.inf


def step_samples(
    x_mm: np.ndarray, spacing_mm: float, fraction: float = STEP_FRACTION, most: int = STEP_SAMPLES[1]
) -> int:
    """w: the samples in ``fraction`` * s of forward travel (longer lines average more noise, but
    must stay short against the cycle so its curvature does not count as a step)."""
    if x_mm.size < 2:
        return STEP_SAMPLES[0]
    per_sample = travel_per_sample(x_mm)
    w = round(fraction * spacing_mm / per_sample) if np.isfinite(per_sample) else 0
    return int(np.clip(w, STEP_SAMPLES[0], most))


@dataclass(frozen=True)
class StemCycles:
    """The stems found in one trace, one entry per stem in travel order (each ends with its slip)."""

    release_index: np.ndarray  # last sample before each slip
    release_x_mm: np.ndarray
    release_t_s: np.ndarray
    release_fx_n: np.ndarray  # Fx at the slip (flank fit)
    max_index: np.ndarray  # the cycle's largest sample (after light smoothing)
    max_x_mm: np.ndarray
    max_t_s: np.ndarray
    max_fx_n: np.ndarray  # the cycle's maximum (local quadratic fit)
    step_n: np.ndarray  # the slip's jump: + a drop, - a jump up
    noise_n: float  # noise level of the trace (sigma estimate)
    threshold_n: float  # the |step| a slip had to reach
    min_distance_mm: float
    beyond_t: int = 0  # slips found beyond the row's declared t, the least significant, left out

    def __len__(self) -> int:
        return int(self.release_index.size)

    def values(self, quantity: str) -> np.ndarray:
        """Per stem: ``"max"`` (what exact mode's table holds) or ``"release"`` (what the PRBM models)."""
        return self.max_fx_n if quantity == "max" else self.release_fx_n

    def positions(self, quantity: str) -> np.ndarray:
        return self.max_x_mm if quantity == "max" else self.release_x_mm

    def times(self, quantity: str) -> np.ndarray:
        return self.max_t_s if quantity == "max" else self.release_t_s


def _one_sided_lines(fx: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """For each pair (i, i + 1): the line through fx[i - w + 1 .. i] read at i + 0.5 and the line
    through fx[i + 1 .. i + w] read at i + 0.5 (least squares; NaN where a side has fewer than w)."""
    n = fx.size
    left = np.full(n - 1, np.nan)
    right = np.full(n - 1, np.nan)
    if n < w + 1:
        return left, right
    # least-squares line through w equally spaced samples, read at offset e from the window's centre:
    # mean + slope * e, slope = sum(k - c) f / sum((k - c)^2); both sums are moving dot products
    k = np.arange(w, dtype=float) - (w - 1) / 2.0
    weights_mean = np.full(w, 1.0 / w)
    weights_slope = k / float(np.sum(k * k))
    e = (w - 1) / 2.0 + 0.5  # from the window's centre to half a sample past its edge
    mean = np.convolve(fx, weights_mean[::-1], mode="valid")  # window starting at j: fx[j .. j + w - 1]
    slope = np.convolve(fx, weights_slope[::-1], mode="valid")
    # left line for pair i: window ending at i (start j = i - w + 1), read forward
    lo = w - 1
    left[lo:] = (mean + slope * e)[: n - 1 - lo]
    # right line for pair i: window starting at i + 1, read backward
    right[: n - w] = (mean - slope * e)[1:]
    return left, right


@dataclass(frozen=True)
class _PairStats:
    """Per pair of samples (i, i + 1), from the two one-sided w-sample lines."""

    step: np.ndarray  # the jump of the trace between them (+ a fall)
    kink: np.ndarray  # the change of its slope (right minus left, per sample)
    slope: np.ndarray  # the mean of the two slopes (per sample)


def _pair_stats(fx: np.ndarray, w: int) -> _PairStats:
    """0 within w samples of the trace's ends (no slip is that close to an end: the bar meets the
    first stem after the plot starts, and travels on after the last one)."""
    left, right = _one_sided_lines(fx, w)
    step = left - right
    k = np.arange(w, dtype=float) - (w - 1) / 2.0
    slope = np.convolve(fx, (k / float(np.sum(k * k)))[::-1], mode="valid")
    kink = np.full(fx.size - 1, np.nan)
    mean_slope = np.full(fx.size - 1, np.nan)
    if fx.size >= 2 * w:
        kink[w - 1 : fx.size - w] = slope[w:] - slope[: fx.size - 2 * w + 1]
        mean_slope[w - 1 : fx.size - w] = 0.5 * (slope[w:] + slope[: fx.size - 2 * w + 1])
    for a in (step, kink, mean_slope):
        a[~np.isfinite(a)] = 0.0
    return _PairStats(step, kink, mean_slope)


def _kink_gain(w: int) -> float:
    """Standard deviation of the slope change of two disjoint w-sample lines, per unit noise."""
    k = np.arange(w, dtype=float) - (w - 1) / 2.0
    return float(np.sqrt(2.0 / np.sum(k * k)))


def _shared_out(wanted: np.ndarray, budget: int) -> np.ndarray:
    """``budget`` whole slips shared out in proportion to ``wanted`` (largest remainders first)."""
    share = wanted * (budget / float(np.sum(wanted)))
    whole = np.floor(share).astype(int)
    left = budget - int(np.sum(whole))
    whole[np.argsort(-(share - whole), kind="stable")[:left]] += 1
    return whole


def _at_most(release: np.ndarray, score: np.ndarray, stems: int | None) -> tuple[np.ndarray, int]:
    """The ``stems`` most significant slips (``score``: the step-or-kink score of their pair) where
    more are found than the row's declared t, and how many were left out. With noise a long rise
    makes a slip of the noise now and then (2 % of the draws of a wheat row at 8 % noise): one within
    the first stem's rise cut its cycle, and the plot's maximum, short. The count still differs from
    t: the plot is flagged peak_count_mismatch (a t typed wrong is not hidden)."""
    if stems is None or stems < 1 or release.size <= stems:
        return release, 0
    kept = np.sort(release[np.argsort(-score[release], kind="stable")[:stems]])
    return kept, int(release.size - stems)


def _loaded(
    release: np.ndarray, fx: np.ndarray, top_mm: np.ndarray, window_mm: float, floor_n: float
) -> np.ndarray:
    """The slips whose stem carried a load: a release force (the flank fit before it) of at least the
    slips' own threshold ``floor_n`` (N). A stem lets go of no more than it carried, so a "slip" at
    about zero force is the noise of a bar standing still before the row (measured: one such, in the
    first of 900 standstill samples at 0.03 N of noise, had the gaps between it and the first stem's
    slip 540 mm later filled with 36 stems)."""
    if release.size == 0:
        return release
    values = np.array([flank_value(fx, top_mm, int(j), window_mm) for j in release], dtype=float)
    return release[values >= floor_n]


def _fill_gaps(
    pairs: np.ndarray, x_pair: np.ndarray, score: np.ndarray, spacing_mm: float, budget: int | None = None
) -> np.ndarray:
    """Slips the step missed, placed by the row's spacing: between two slips found about k spacings
    apart (k >= 2) lie k - 1 more (a stem that takes over at the force the last one let go of: the
    trace only bends there). Each is the pair of the largest step-or-kink score within GAP_REACH
    spacings of its place on the even subdivision. Not before the first slip (the first stem bends
    farther than one spacing before it slips) nor after the last. ``budget``: at most that many in
    all where the row's t is declared (t less the slips found; the nominal spacing of a row with
    missing plants is shorter than its gaps), shared out in proportion to the gaps' k - 1."""
    if pairs.size < 2 or not spacing_mm > 0:
        return pairs
    gaps = np.diff(x_pair[pairs])
    ks = np.maximum(np.round(gaps / spacing_mm).astype(int), 1)
    if budget is not None and int(np.sum(ks - 1)) > max(budget, 0):
        ks = 1 + _shared_out(ks - 1, max(budget, 0))
    out: list[int] = [int(pairs[0])]
    for (a, b), gap, k in zip(itertools.pairwise(pairs), gaps.tolist(), ks.tolist(), strict=True):
        for j in range(1, k):
            centre = x_pair[a] + gap * j / k
            lo = int(np.searchsorted(x_pair, centre - GAP_REACH * spacing_mm, side="left"))
            hi = int(np.searchsorted(x_pair, centre + GAP_REACH * spacing_mm, side="right"))
            lo, hi = max(lo, int(a) + 1), min(hi, int(b))
            if hi > lo:
                out.append(lo + int(np.argmax(score[lo:hi])))
        out.append(int(b))
    return np.array(sorted(set(out)), dtype=np.intp)


def _step_over_hinge(fx: np.ndarray, release: np.ndarray, w: int) -> np.ndarray:
    """For each release sample j: how much better (in residual sum of squares) two lines with a jump
    between j and j + 1 explain the 2w samples around it than the best continuous broken line
    (a kink anywhere in them). A slip gains its jump^2 * w / 2 or so; a kink gains only noise
    (chi^2 of one degree of freedom, in noise^2 units)."""
    n = 2 * w
    k = np.arange(n, dtype=float)
    starts = np.clip(release - w + 1, 0, fx.size - n)
    windows = fx[starts[:, None] + np.arange(n)]  # (c, n)
    cut = np.clip(release - starts + 1, 2, n - 2)[:, None]  # first sample after the jump, per window
    right = (k[None, :] >= cut).astype(float)
    # two lines with a jump: [1, k, right, right * k]
    a_step = np.stack([np.ones_like(right), np.broadcast_to(k, right.shape), right, right * k], axis=-1)
    rss_step = _batched_rss(a_step, windows)
    # the broken line with its kink at sample p (every p): [1, k, max(k - p, 0)]
    p = k[1:-2]  # kinks with at least two samples after them (else the column is not independent)
    hinge = np.maximum(k[None, :] - p[:, None], 0.0)  # (p, n)
    a_hinge = np.stack([np.ones(hinge.shape), np.broadcast_to(k, hinge.shape), hinge], axis=-1)
    rss_hinge = np.min(_batched_rss(a_hinge[None, :, :, :], windows[:, None, :]), axis=1)
    return rss_hinge - rss_step


def _jump_over_bend(fx: np.ndarray, release: np.ndarray, w: int) -> np.ndarray:
    """`_step_over_hinge` with curved sides: two quadratics with a jump between j and j + 1 against
    two quadratics joined without one anywhere in the 2w samples (a kink, or a change of curvature:
    the chain closing, a rounded maximum, the bar reaching the first stem). Long lines over a curved
    flank step where it bends; this asks the jump to explain more than a bend does."""
    n = 2 * w
    k = np.arange(n, dtype=float) / n  # scaled: k^2 stays of order 1
    starts = np.clip(release - w + 1, 0, fx.size - n)
    windows = fx[starts[:, None] + np.arange(n)]
    cut = np.clip(release - starts + 1, 3, n - 3)[:, None]
    right = (np.arange(n)[None, :] >= cut).astype(float)
    d = k[None, :] - cut / n
    one, kk = np.ones_like(right), np.broadcast_to(k, right.shape)
    rss_step = _batched_rss(np.stack([one, kk, kk**2, right, right * d, right * d**2], axis=-1), windows)
    p = k[2 : -3 : max(1, w // 20)]  # joins with at least three samples after them
    h = np.maximum(k[None, :] - p[:, None], 0.0)  # (p, n)
    kb = np.broadcast_to(k, h.shape)
    a_bend = np.stack([np.ones(h.shape), kb, kb**2, h, h**2], axis=-1)
    rss_bend = np.min(_batched_rss(a_bend[None, :, :, :], windows[:, None, :]), axis=1)
    return rss_bend - rss_step


def _batched_rss(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Residual sum of squares of the least-squares fits of y (..., n) by the columns of a (..., n, q)."""
    ata = np.einsum("...nq,...nr->...qr", a, a)
    aty = np.einsum("...nq,...n->...q", a, y)
    coef = np.linalg.solve(ata + 1e-12 * np.eye(ata.shape[-1]), aty[..., None])[..., 0]
    resid = y - np.einsum("...nq,...q->...n", a, coef)
    return np.einsum("...n,...n->...", resid, resid)


def _with_large_falls(
    release: np.ndarray,
    x: np.ndarray,
    fx: np.ndarray,
    t: np.ndarray,
    spacing_mm: float,
    settings: PeakSettings,
    w: int,
) -> np.ndarray:
    """Add the closed-form reader's stems (a fall of 15 % within half a spacing) that no slip found
    here is near, where that fall is steep: within w samples (about a fifth of a spacing). A load
    cell's filter spreads a large drop over several samples, which is a steep flank, not a jump, to
    the step test; but the smooth decline after a rounded maximum (deep bars: the force falls by
    two thirds over a spacing before the stem slips) falls 15 % within half a spacing too."""
    peaks = find_stem_peaks(x, fx, t, spacing_mm, settings)
    falls = peaks.index
    if not falls.size:
        return release
    half = max(w // 2, 1)
    steep = [
        float(np.max(fx[max(j - half, 0) : j + 1]) - np.min(fx[j + 1 : j + 1 + half])) >= peaks.prominence_n
        for j in falls.tolist()
        if j + 1 < fx.size
    ]
    falls = falls[: len(steep)][np.array(steep, dtype=bool)]
    min_mm = settings.min_distance_fraction * spacing_mm
    if release.size and falls.size:
        near = np.min(np.abs(x[falls][:, None] - x[release][None, :]), axis=1) < min_mm
        falls = falls[~near]
    return np.sort(np.concatenate([release, falls])).astype(np.intp)


def _place_release(fx: np.ndarray, pair: int, sign: float, reach: int) -> int:
    """The largest single-sample fall (sign +) or rise (sign -) within `reach` samples of the pair."""
    lo, hi = max(pair - reach, 0), min(pair + reach, fx.size - 2)
    jumps = sign * (fx[lo : hi + 1] - fx[lo + 1 : hi + 2])
    return lo + int(np.argmax(jumps))


def _quadratic_window(fx: np.ndarray, lo: int, hi: int, ext_lo: float, ext_hi: float) -> float:
    """The largest value of the least-squares quadratic through fx[lo .. hi] over [lo - ext_lo,
    hi + ext_hi] (sample index as abscissa: equally spaced in time, like the closed-form reader)."""
    n = hi - lo + 1
    if n < 3:
        return float(np.max(fx[lo : hi + 1]))
    k = np.arange(n, dtype=float)
    degree = 2 if n >= 6 else 1
    coef = np.polyfit(k, fx[lo : hi + 1], degree)
    a, b = -ext_lo, n - 1 + ext_hi
    points = [a, b]
    if degree == 2 and coef[0] < 0:
        vertex = -coef[1] / (2.0 * coef[0])
        if a < vertex < b:
            points.append(vertex)
    return float(np.max(np.polyval(coef, np.array(points))))


def _cap_reach_mm(window_mm: float, cycle_mm: float, noisy: float) -> float:
    """How far (travel, mm) each side of its largest sample a cycle's cap may reach: ``window_mm`` on a
    clean trace, the whole cycle from NOISY on, log-linear between. Near a fold the force falls ever
    faster toward the slip, so on a clean trace a wider window would bend the fit; with noise a
    narrow cap is the few samples around the largest noisy one and reads high by about a noise level
    (a wheat row's rounded maximum at 2-15 % noise: +2.3 % median, up to +18 %), while the whole cap
    within ``drop_n`` of a rounded maximum is a parabola's to a fraction of a percent."""
    if noisy <= 0.0 or not cycle_mm > window_mm > 0.0:
        return window_mm
    return float(window_mm * (cycle_mm / window_mm) ** noisy)


def _cycle_max(
    fx: np.ndarray, top_mm: np.ndarray, a: int, b: int, window_mm: float, drop_n: float, noisy: float = 0.0
) -> tuple[int, float]:
    """(index of the largest smoothed sample, fitted maximum) of the cycle fx[a .. b].

    The quadratic is fitted to the cap of the maximum: the samples next to it whose smoothed force is
    within ``drop_n`` of it, at most ``_cap_reach_mm`` of travel each side, never beyond the cycle."""
    smooth = np.full(fx.size, -np.inf)
    smooth[a : b + 1] = _smoothed(fx[a : b + 1], SMOOTH_HALF)  # not across the slips
    i = a + int(np.argmax(smooth[a : b + 1]))
    reach_mm = _cap_reach_mm(window_mm, float(top_mm[b] - top_mm[a]), noisy)
    lo = max(int(np.searchsorted(top_mm, top_mm[i] - reach_mm, side="left")), a)
    hi = min(int(np.searchsorted(top_mm, top_mm[i] + reach_mm, side="right")) - 1, b)
    low = smooth < smooth[i] - drop_n
    before = np.nonzero(low[lo:i])[0]
    after = np.nonzero(low[i + 1 : hi + 1])[0]
    lo = lo + int(before[-1]) + 1 if before.size else lo
    hi = i + int(after[0]) if after.size else hi
    lo, hi = min(lo, i), max(hi, i)
    while hi - lo + 1 < CAP_SAMPLES and (lo > a or hi < b):  # enough samples to fit
        lo, hi = max(lo - 1, a), min(hi + 1, b)
    value = _quadratic_window(fx, lo, hi, 0.5 if lo == a and a > 0 else 0.0, 0.5 if hi == b else 0.0)
    return i, value


def trace_maximum(x_mm: np.ndarray, fx_n: np.ndarray, spacing_mm: float, settings: PeakSettings) -> float:
    """The largest maximum of the whole trace read as one cycle (the cap fit of `_cycle_max`), N; NaN
    where it does not stand out of the noise by settings.prominence_noise_factor noise levels."""
    x = np.asarray(x_mm, dtype=float)
    fx = np.asarray(fx_n, dtype=float)
    noise = estimate_noise(fx)
    if fx.size < CAP_SAMPLES or not np.isfinite(noise) or not np.all(np.isfinite(x)):
        return float("nan")
    largest = float(np.max(fx))
    drop_n = max(CAP_FRACTION * largest, CAP_NOISE * noise)
    top_mm = np.maximum.accumulate(x)
    noisy = noise_weight(noise, largest)
    _, value = _cycle_max(fx, top_mm, 0, fx.size - 1, settings.flank_fraction * spacing_mm, drop_n, noisy)
    return value if value > settings.prominence_noise_factor * noise else float("nan")


def _smoothed(fx: np.ndarray, half: int) -> np.ndarray:
    """Moving mean over 2 * half + 1 samples (shorter at the ends): only to locate a maximum."""
    if half <= 0 or fx.size < 3:
        return fx
    c = np.concatenate(([0.0], np.cumsum(fx)))
    idx = np.arange(fx.size)
    lo = np.maximum(idx - half, 0)
    hi = np.minimum(idx + half + 1, fx.size)
    return (c[hi] - c[lo]) / (hi - lo)


def _step_sigma(noise_n: float, w: int) -> float:
    """The step of two w-sample lines read half a sample out: sigma * sqrt(2 (4w + 2) / (w (w + 1)))."""
    return float(noise_n * np.sqrt(2.0 * (4 * w + 2) / (w * (w + 1))))


@dataclass(frozen=True)
class _Slips:
    release: np.ndarray  # the last sample before each slip found at this scale
    gain: np.ndarray  # how much better a jump explains its samples than a kink (noise^2): which scale
    threshold_n: float
    stats: _PairStats  # the lines' step, slope and kink at every pair of samples, at this scale


def _slips_at_scale(
    fx: np.ndarray,
    x_pair: np.ndarray,
    w: int,
    noise: float,
    largest: float,
    min_mm: float,
    settings: PeakSettings,
    noisy: float,
) -> _Slips:
    """The slips that lines of w samples find: local maxima of |step| above the threshold, placed at
    the largest one-sample jump near them, that jump from one sample to the next (asked less as the
    noise grows) and explain their samples better than any kink."""
    stats = _pair_stats(fx, w)
    step = stats.step
    step_sigma = _step_sigma(noise, w)
    threshold = max(settings.slip_noise_factor * step_sigma, settings.slip_fraction * largest)
    if threshold <= 0:
        threshold = np.finfo(float).tiny
    score = np.abs(step)
    pairs = thin_by_travel(np.flatnonzero(score >= threshold), x_pair, score, min_mm)
    signs = np.sign(step[pairs])
    # on a clean trace the largest one-sample jump near the pair places the slip; with noise that
    # is as often a noise sample's: the lines' own best pair places it, searched ever closer
    reach = round(w // 2 * (1.0 - noisy))
    release = np.array(
        [_place_release(fx, int(p), float(sg), reach) for p, sg in zip(pairs, signs, strict=True)],
        dtype=np.intp,
    )
    gain = np.zeros(release.size)
    # a slip is a jump from one sample to the next: a kink (the chain closing, the bar starting or
    # stopping) makes the long lines step near it, but not the samples themselves
    if release.size:
        jump = signs * (fx[release] - fx[release + 1] + stats.slope[release])
        gain = _step_over_hinge(fx, release, w)
        if noisy > 0:  # with noise the lines are long and the flanks they span curved
            gain = (1.0 - noisy) * gain + noisy * _jump_over_bend(fx, release, w)
        # where the noise is measurable its term guards, and half the floor will do (a dense row's
        # fold jumps by a third of its step); on a trace with next to no noise the whole floor
        # stands (the closed form's kinks jump by up to it)
        noise_n, floor_n = JUMP_NOISE * np.sqrt(2.0) * noise, settings.slip_fraction * largest
        jump_n = max(noise_n, JUMP_FRACTION * floor_n) if noise_n >= JUMP_FRACTION * floor_n else floor_n
        # with noise the jump asked for falls to none (a jump the wrong way by 3 of its sigmas)
        jump_n = _blend(jump_n, -3.0 * np.sqrt(2.0) * noise, noisy)
        keep = (jump >= jump_n) & (gain >= _blend(SLIP_GAIN, NOISY_GAIN, noisy) * noise**2)
        release, gain = release[keep], gain[keep]  # (in noise^2 when two scales are compared: noisy)
    return _Slips(release, gain, threshold, stats)


def _slips_both_scales(found: list[_Slips], x_pair: np.ndarray, min_mm: float) -> _Slips:
    """The slips of the two scales (``found``, shortest first): the clean trace's lines, which keep a
    fold's or a dense row's short features apart, and the lines grown with the noise, which average
    it (one scale on a clean trace). Of a slip both find, the one a jump explains better (the long
    lines of a rounded maximum step with its curvature, next to the slip). Threshold and
    statistics: the longest scale's."""
    if len(found) == 1:
        return found[0]
    release = np.concatenate([f.release for f in found])
    gain = np.concatenate([f.gain for f in found])
    kept = thin_by_travel(np.arange(release.size), x_pair[release], gain, min_mm)
    order = np.argsort(release[kept], kind="stable")
    return replace(found[-1], release=release[kept][order], gain=gain[kept][order])


def _cycle_values(
    fx: np.ndarray,
    top_mm: np.ndarray,
    release: np.ndarray,
    window_mm: float,
    drop_n: float,
    noisy: float,
    noise: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cycle (each ends at a release sample): its release force, the index of its largest
    smoothed sample and its maximum (N), each cycle read on its own (never across a slip)."""
    rel_fx, max_i, max_fx = [], [], []
    start = 0
    for j in release.tolist():
        release_n = flank_value(fx, top_mm, j, window_mm, start=start)
        i, value = _cycle_max(fx, top_mm, start, j, window_mm, drop_n, noisy)
        if release_n < value - drop_n:  # falling into the slip, ever faster: a shorter flank
            short = FALLING_FLANK * window_mm
            release_n = flank_value(fx, top_mm, j, short, start=start, min_samples=FALLING_SAMPLES)
        rel_fx.append(release_n)
        max_i.append(i)
        # the release is a floor of the maximum (a saw-tooth's is at its slip); with noise only beyond
        # its own scatter (a short flank read at its end), or the larger of two noisy reads is kept
        max_fx.append(max(value, release_n - noisy * RELEASE_SCATTER * noise))
        start = j + 1
    return np.array(rel_fx, dtype=float), np.array(max_i, dtype=np.intp), np.array(max_fx, dtype=float)


def find_stem_cycles(
    x_mm: np.ndarray,
    fx_n: np.ndarray,
    t_s: np.ndarray,
    spacing_mm: float,
    settings: PeakSettings,
    stems: int | None = None,
) -> StemCycles:
    """Every stem of one plot's trace (samples in time order, x interpolated at force times);
    ``stems``, the row's t where it is declared, bounds the slips placed by the spacing."""
    x, fx, t, noise, min_mm = reader_inputs(x_mm, fx_n, t_s, spacing_mm, settings)
    e_i, e_f = np.empty(0, np.intp), np.empty(0)
    noisy = noise_weight(noise, float(np.max(fx))) if fx.size else 0.0
    fraction = _blend(STEP_FRACTION, NOISY_STEP[0], noisy)
    w = step_samples(x, spacing_mm, fraction, round(_blend(STEP_SAMPLES[1], NOISY_STEP[1], noisy)))
    if fx.size < 2 * w + 2 or not np.isfinite(noise):
        return StemCycles(e_i, e_f, e_f, e_f, e_i, e_f, e_f, e_f, e_f, noise, float("nan"), min_mm)
    top_mm = np.maximum.accumulate(x)
    largest = float(np.max(fx))
    x_pair = 0.5 * (x[:-1] + x[1:])  # the travel itself: after an encoder reset stems are still apart
    scales = sorted({min(step_samples(x, spacing_mm), w), w})
    each = [_slips_at_scale(fx, x_pair, v, noise, largest, min_mm, settings, noisy) for v in scales]
    found = _slips_both_scales(each, x_pair, min_mm)
    release = found.release
    threshold, stats = found.threshold_n, found.stats  # the longest scale: w
    step = stats.step
    step_sigma = _step_sigma(noise, w)
    with np.errstate(divide="ignore", invalid="ignore"):  # a noiseless trace: any step is a slip
        score = np.nan_to_num(np.abs(step) / step_sigma + np.abs(stats.kink) / (noise * _kink_gain(w)))
    # with noise the long lines confirm a slip: one whose step they see below slip_noise_factor of
    # its sigmas is the noise's (a single one in a wheat stem's long rise had 30 stems filled behind it)
    with np.errstate(divide="ignore", invalid="ignore"):
        steps_seen = np.nan_to_num(np.abs(step[release]) / step_sigma, nan=np.inf)
    release = release[steps_seen >= noisy * settings.slip_noise_factor]
    window_mm = settings.flank_fraction * spacing_mm
    release = _with_large_falls(release, x, fx, t, spacing_mm, settings, w)
    release = _loaded(release, fx, top_mm, window_mm, threshold)
    release, beyond_t = _at_most(release, score, stems)
    release = _fill_gaps(release, x_pair, score, spacing_mm, None if stems is None else stems - release.size)
    release = np.unique(release)  # two slips on one pair cannot be
    drop_n = max(CAP_FRACTION * largest, CAP_NOISE * noise)
    rel_fx, max_i, max_fx = _cycle_values(fx, top_mm, release, window_mm, drop_n, noisy, noise)
    mi = max_i
    return StemCycles(
        release_index=release,
        release_x_mm=x[release],
        release_t_s=t[release],
        release_fx_n=rel_fx,
        max_index=mi,
        max_x_mm=x[mi],
        max_t_s=t[mi],
        max_fx_n=max_fx,
        step_n=step[release].astype(float),
        noise_n=noise,
        threshold_n=threshold,
        min_distance_mm=min_mm,
        beyond_t=beyond_t,
    )
