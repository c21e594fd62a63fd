# August Stemman BS129 pantograph (frame 1972), as measured for the 1983 thesis
# (Table 3.1), with the head-suspension stop law of Eq. (3.1) and the test rig of Sec. 3.5.
# Every value carries its unit; `initial_guess: true` marks values the thesis does not give
# (identification targets or modelling choices), which `python -m fit` starts from.

frame:
  l1:     {value: 1.640,   unit: m,        note: "length of lower link"}
  l2:     {value: 2.1415,  unit: m,        note: "length of upper link"}
  r1:     {value: 0.823,   unit: m,        note: "base pivot to lower-link c.o.m. (uniform link)"}
  r2:     {value: 0.974,   unit: m,        note: "knuckle to upper-link c.o.m."}
  rb:     {value: 0.130,   unit: m,        note: "base-spring moment arm about pivot G"}
  offst:  {value: 0.500,   unit: m,        note: "base pivot to the line of symmetry"}
  theta0: {value: 0.97,    unit: rad,      note: "moment arm to lower-link centreline"}
  m1:     {value: 30.85,   unit: kg,       note: "lower link (TSC report data)"}
  m2:     {value: 19.10,   unit: kg,       note: "upper link"}
  mc:     {value: 7.075,   unit: kg,       note: "control bar, top of upper link"}
  mk:     {value: 5.72,    unit: kg,       note: "knuckle, end of lower link"}
  I1:     {value: 7.305,   unit: kg m^2,   note: "lower link about its c.o.m. (slender rod)"}
  I2:     {value: 7.650,   unit: kg m^2,   note: "upper link about its c.o.m. (slender rod)"}
  K_b:    {value: 65000.0, unit: N/m,      note: "base frame spring rate"}
  B_b:    {value: 10.0,    unit: N m s/rad, note: "base-pivot rotational damping (nominal estimate)"}
  B_bc:   {value: 1.0,     unit: N m,      note: "base-pivot rotational Coulomb friction"}
  PRETEN: {value: 11650.0, unit: N,        note: "base-spring pretension, arm vertical (design estimate)"}

head:
  m_h:    {value: 13.10,   unit: kg,       note: "head mass"}
  K_h:    {value: 9580.0,  unit: N/m,      note: "head suspension spring rate (break-away region)"}
  B_h:    {value: 300.0,   unit: N s/m,    note: "head suspension damping (design data estimate)"}
  B_hc:   {value: 10.0,    unit: N,        note: "head suspension Coulomb friction"}
  BRKWY:  {value: 260.0,   unit: N,        note: "precompression, force to separate head from frame"}
  K_hstf: {value: 200000.0, unit: N/m,     note: "stiffness on the stops (Region I of Fig. 3.4)"}
  w:      {value: 0.001,   unit: m,        note: "width of the transition region II"}
  B_imp:  {value: 0.0,     unit: N s/m,    initial_guess: true,
           note: "extra damping moving into the stops (Fig. 3.5 gives no number; 0 = off)"}

rig:
  K_f:    {value: 60000.0, unit: N/m,      initial_guess: true,
           note: "head-flex spring between ram and reduced head mass (Sec. 3.5, not given)"}
  c_f:    {value: 0.0,     unit: N s/m,    initial_guess: true,
           note: "damping in parallel with the head-flex spring (0 = off)"}
  m_red:  {value: 6.0,     unit: kg,       initial_guess: true,
           note: "reduced head mass, 1/3 of flexible members plus suspension unit (not given)"}

smoothing:
  head_velocity: {value: 0.005, unit: m/s,   note: "width of the smoothed sign, head Coulomb friction"}
  frame_rate:    {value: 0.002, unit: rad/s, note: "width of the smoothed sign, base-pivot friction"}
  contact:       {value: 0.0001, unit: m,    note: "width of the smoothed one-sided contact"}

environment:
  g: {value: 9.81, unit: m/s^2}

operating:
  height: {value: 2.0, unit: m, note: "static control-bar height of the tests"}
  # "the base spring tension has been adjusted to yield the nominal 90 N uplift force at an
  # operating height of 2.0 meters" (Sec. 3.3): PRETEN is recalibrated to give this uplift at
  # the operating height. Remove the line to keep PRETEN as written above.
  calibrate_uplift: {value: 90.0, unit: N}

# What `python -m fit --config bs129.yaml` fits, to which data, and how.
fit:
  dataset: datasets/bs129-sweep        # relative to the current folder or to this file's project
  parameters:                          # config keys; fitted in bounded log space (K_h's
                                       # upper bound at most head.K_hstf, the stops' rate)
    head.K_h:   {bounds: [1000.0, 100000.0]}
    head.B_h:   {bounds: [5.0, 5000.0]}
    head.BRKWY: {bounds: [20.0, 2000.0]}
    rig.K_f:    {bounds: [2000.0, 2.0e+6]}
    rig.m_red:  {bounds: [0.2, 50.0]}
  split:
    heldout_hz: [3.0, 7.0, 11.0]       # held out of the fit, to measure the gap
    fit_max_hz: 13.5                   # the lumped model's stated range (thesis: 0-13 Hz);
                                       # runs above are held out too
  windows:
    length_s: 0.5                      # multiple shooting: short windows from measured positions
    per_run: 6
    skip_s: 1.0
  channels: [frame_m, head_rel_m]
  ram_smoothing: auto                  # the recorded ram smoothed before it drives the model:
                                       # auto | periodic | local | none (docs/diagnose.md)
  start_offsets: true                  # fit offsets of each window's measured start positions
  bands_hz: [5.5, 13.5]                # gap reported for < 5.5 Hz, 5.5-13.5 Hz, > 13.5 Hz
  optimiser:
    max_iterations: 40
    tolerance: 1.0e-6
  output: results
