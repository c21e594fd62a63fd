"""`fit.diagnose`: a config and a dataset in, a `Diagnosis` (the `diagnosis.json` document)
out. `DiagnoseInputs.load` checks everything before any work; `diagnose` runs the pipeline
(`diagnosis.diagnose`) on it."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import SimpleNamespace

from pantojax import Config, Dataset, InputError, load_config, load_dataset

from .._checks import check_dataset
from .._run import split_runs
from .._spec import FitSpec, parse_fit_spec
from . import diagnosis
from .baseline import fitted_elsewhere, fitted_values
from .effects import NAMES
from .options import DiagnoseOptions, parse_options
from .refit import split_test
from .result import Diagnosis


def _to_stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def check_only(only: str | Sequence[str], *, where: str = "only") -> tuple[str, ...]:
    """The candidate names to consider (a sequence, or one comma-separated string), checked
    against the catalogue."""
    if isinstance(only, str):
        names = tuple(n.strip() for n in only.split(",") if n.strip())
    else:
        names = tuple(only)
    if not names:
        raise InputError(f"names no candidate: give comma-separated names from:"
                         f" {', '.join(NAMES)}", where=where)
    bad = [n for n in names if n not in NAMES]
    if bad:
        raise InputError(
            f"unknown candidate {bad[0]!r} (expected names from: {', '.join(NAMES)})",
            where=where,
        )
    return names


@dataclasses.dataclass(frozen=True)
class DiagnoseInputs:
    """A diagnosis checked and ready to run."""

    config: Config
    spec: FitSpec
    dataset: Dataset
    options: DiagnoseOptions
    fitted: str | None = None
    only: tuple[str, ...] | None = None

    @classmethod
    def load(
        cls,
        config: Config | str | Path,
        *,
        dataset: str | Path | None = None,
        fitted: str | Path | None = None,
        only: str | Sequence[str] | None = None,
        warn: Callable[[str], None] = _to_stderr,
    ) -> DiagnoseInputs:
        """Read and check a diagnosis before any work (InputError on bad input).

        Arguments:
            config: a `Config`, or a config file (a bare name is looked up in ./, then
                configs/); its `diagnose:` section gives the options.
            dataset: a dataset folder instead of the config's `fit.dataset`.
            fitted: a `fitted.json` to take the baseline from instead of fitting it.
            only: restrict the catalogue to these candidate names (or one
                comma-separated string of them).
            warn: where the dataset's plausibility warnings go (default: stderr).
        """
        cfg = config if isinstance(config, Config) else load_config(str(config))
        opts = parse_options(cfg)
        spec = parse_fit_spec(cfg, dataset_override=None if dataset is None else str(dataset))
        if fitted is not None:
            fitted = str(fitted)
            if not Path(fitted).is_file():
                raise InputError("no such file (expected a fitted.json)", where=fitted)
            fitted_values(fitted, spec)  # checked before any work
        only = None if only is None else check_only(only)
        ds = load_dataset(spec.dataset)
        check_dataset(cfg, spec, ds, warn)
        _check_test_runs(opts, spec, ds, cfg.path)
        _check_burn_in(opts, spec, ds, cfg.path)
        if fitted is not None and (note := fitted_elsewhere(fitted, ds)):
            warn(note)
        return cls(cfg, spec, ds, opts, fitted, only)


def _check_burn_in(opts: DiagnoseOptions, spec: FitSpec, ds: Dataset, where: str) -> None:
    """Every diagnosis window is `diagnose.burn_in_s` longer than the fit's: it must still
    fit in the shortest run after `fit.windows.skip_s`."""
    if not opts.burn_in_s:
        return
    shortest = min(ds.runs, key=lambda r: r.duration_s)
    need = spec.skip_s + spec.window_s + opts.burn_in_s
    if need > shortest.duration_s:
        raise InputError(
            f"run {shortest.id!r} ({shortest.duration_s:.3g} s long) is too short for the"
            f" diagnosis's windows: fit.windows.skip_s + length_s + diagnose.burn_in_s ="
            f" {spec.skip_s:g} + {spec.window_s:g} + {opts.burn_in_s:g} s; expected at most"
            f" {shortest.duration_s:.3g} s",
            where=where,
        )


def _check_test_runs(opts: DiagnoseOptions, spec: FitSpec, ds: Dataset, where: str) -> None:
    """The refits are judged on runs they were not fitted to (`refit.split_test`): the
    split must leave runs on both sides (checked here, before the baseline fit)."""
    freqs = ", ".join(f"{f:g}" for f in sorted({r.frequency_hz for r in ds.runs}))
    if opts.test_hz:
        named = [r for r in ds.runs if any(abs(r.frequency_hz - h) < 1e-6 for h in opts.test_hz)]
        if not named:
            raise InputError(
                f"diagnose.test_hz = {list(opts.test_hz)} Hz names no run of the dataset (its"
                f" runs are at {freqs} Hz); name some of those, or leave test_hz out (every"
                " second held-out run)",
                where=where,
            )
        if len(named) == len(ds.runs):
            raise InputError(
                f"diagnose.test_hz = {list(opts.test_hz)} Hz names every run of the dataset;"
                " the refits need at least one run outside it to train on",
                where=where,
            )
        return
    _, held = split_runs(spec, ds)
    train, test = split_test(SimpleNamespace(heldout_ids=held), ds, opts)
    if not test or not train:
        raise InputError(
            f"the diagnosis judges its refits on runs they were not fitted to, and this dataset"
            f" has {len(ds.runs)} run{'s' if len(ds.runs) != 1 else ''} (at {freqs} Hz); it"
            " needs at least 2",
            where=str(ds.root / "manifest.yaml") if ds.root is not None else ds.name,
        )


def diagnose(
    config: Config | str | Path | DiagnoseInputs,
    *,
    dataset: str | Path | None = None,
    fitted: str | Path | None = None,
    only: str | Sequence[str] | None = None,
    refit: bool = True,
    log: Callable[[str], None] | None = None,
) -> Diagnosis:
    """The sim-to-real gap diagnosis of a config's fit on a dataset (docs/diagnose.md).

    Arguments:
        config: a `Config`, a config file, or `DiagnoseInputs` already loaded.
        dataset, fitted, only: as `DiagnoseInputs.load` takes them.
        refit: False stops after the score test (no held-out comparison).
        log: progress sink, one line per call (default: silent).

    Returns:
        the `Diagnosis`; `result.to_json()` is the `diagnosis.json` document.
    """
    if isinstance(config, DiagnoseInputs):
        if dataset is not None or fitted is not None or only is not None:
            raise ValueError("dataset, fitted and only belong to DiagnoseInputs.load when"
                             " config is DiagnoseInputs")
        inputs = config
    else:
        inputs = DiagnoseInputs.load(config, dataset=dataset, fitted=fitted, only=only)
    doc = diagnosis.diagnose(
        inputs.config,
        inputs.spec,
        inputs.dataset,
        fitted=inputs.fitted,
        log=log or (lambda m: None),
        opts=inputs.options,
        only=None if inputs.only is None else list(inputs.only),
        refit=refit,
    )
    arrays = doc.pop("_arrays")
    return Diagnosis.from_document(doc, arrays)
