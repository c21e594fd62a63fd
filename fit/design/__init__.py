"""Test design from the gradients: `python -m fit design`.

The fit's forward-mode Jacobians of its windowed residuals, weighted by the sensor noise and
with each window's nuisance rates profiled out by the fit's own Schur complement, give the
Fisher information of any rig run the model can simulate. `_candidates` lists the runs the
rig can drive, `_information` turns them (and the data in hand) into information matrices,
`_plan` picks the runs that maximise log det within a test-time budget, `_identify` says in
words which parameter combinations stay weak, `_output` writes plan.yaml, design.json and a
figure, and `_cmd` is the command.
"""
