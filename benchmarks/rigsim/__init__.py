"""rigsim: an independent simulator of the BS129 test rig, the withheld-effect benchmark's
data maker.

It shares no code with the model or the catalogue it tests: it imports neither `pantojax`
nor `fit` (`tests/test_rigsim.py` checks that), and writes each piece of physics a second
time in another formulation. It reads `configs/bs129.yaml` as data (Table 3.1, the stop law
constants K_h, BRKWY, K_hstf, w, the PRETEN calibration target).

- `_frame`: the frame in the control-bar height coordinate, energies by complex-step
  Jacobians, tabulated;
- `_rig`: the vector field over many lanes (runs) at once: flexing control bar, hung
  masses, true stops with Hunt-Crossley damping, Dahl (bristle) friction, ram timing,
  backlash, air drag, hardening frame; fixed-step RK4 at 8 kHz, the bristles advanced
  exactly between steps;
- `_record`: sensor lags as discrete filters, noise, anti-alias filter, quantisation,
  pickup, drift; the `pantojax-traces/1` writer;
- `_make`: cases to lanes and to datasets, the detectability D;
- `_cases`: the benchmark's case list;
- `_commanded`: runs driven by a stated ram command (a sum of sines or a sampled trace),
  the test-design benchmark's data maker (`benchmarks/design.py`).

    python -m benchmarks.rigsim --list
    python -m benchmarks.rigsim --write-case link_mode-3 --out DIR [--seed-offset N]
    python -m benchmarks.rigsim --write-case null-h1.3 --out DIR --amplitude-m 0.01 \
        --rate-hz 500 [--height M] [--duration-s S] [--frequencies HZ ...] [--test-hz HZ ...]

The variant options record a case unlike the benchmark's own (other amplitudes, rates,
run lengths, run frequencies, heights); the provenance's rebuild command repeats them.
"""

from ._cases import cases, expected
from ._commanded import simulate_commanded, truth
from ._make import write_cases

__all__ = ["cases", "expected", "simulate_commanded", "truth", "write_cases"]
