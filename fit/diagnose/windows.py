"""Window sets of the diagnosis: stacked, with the start skipped, cut from a dataset."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._spec import FitSpec
from .._windows import WindowSet, cut_windows


def concat_windows(*sets) -> WindowSet:
    """Window sets of distinct runs stacked into one (same grid and channels)."""
    sets = [s for s in sets if s is not None]
    if len({s.response_filter is None for s in sets}) > 1:
        raise ValueError("window sets seen through a recorder filter and not: not stacked")
    run_ids, runs = [], []
    for s in sets:
        runs.append(s.run + len(run_ids))
        run_ids += list(s.run_ids)
    return WindowSet(
        t=np.concatenate([s.t for s in sets]),
        ram=np.concatenate([s.ram for s in sets]),
        target=np.concatenate([s.target for s in sets]),
        mask=np.concatenate([s.mask for s in sets]),
        pos0=np.concatenate([s.pos0 for s in sets]),
        rate0=np.concatenate([s.rate0 for s in sets]),
        run=np.concatenate(runs),
        run_ids=tuple(run_ids),
        channels=sets[0].channels,
        ram_fits=tuple(f for s in sets for f in s.ram_fits),
        ram_rate=(
            np.concatenate([s.ram_rate for s in sets])
            if all(s.ram_rate is not None for s in sets)
            else None
        ),
        response_filter=(
            np.concatenate([s.response_filter for s in sets])
            if all(s.response_filter is not None for s in sets)
            else None
        ),
    )


def _skip_start(W: WindowSet, fraction: float) -> WindowSet:
    """The window set with the first `fraction` of every window masked out."""
    nb = int(round(fraction * (W.t.shape[1] - 1)))
    if nb == 0:
        return W
    mask = W.mask.copy()
    mask[:, :, :nb] = 0.0
    return dataclasses.replace(W, mask=mask, target=W.target * mask)


def _cut(spec: FitSpec, ds, ids, rate_hz, burn_in_s: float = 0.0) -> WindowSet | None:
    """Windows of `spec`'s length plus a leading burn-in whose samples are masked out."""
    if not ids:
        return None
    W = cut_windows(
        ds,
        list(ids),
        channels=spec.channels,
        length_s=spec.window_s + burn_in_s,
        per_run=spec.windows_per_run,
        skip_s=spec.skip_s,
        rate_hz=rate_hz,
        ram_smoothing=spec.ram_smoothing,
    )
    nb = int(round(burn_in_s * rate_hz))
    if nb == 0:
        return W
    mask = W.mask.copy()
    mask[:, :, :nb] = 0.0
    return dataclasses.replace(W, mask=mask, target=W.target * mask)
