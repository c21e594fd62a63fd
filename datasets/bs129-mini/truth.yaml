format: pantojax-truth/1
dataset: bs129-mini
warning: 'truth behind a synthetic dataset: for tests and benchmarks only; no fitting code may read this
  file'
generator: scripts/make_bs129_sweep.py --mini
seed: 1983
fit_targets:
  head.K_h:
    value: 10250.0
    unit: N/m
  head.B_h:
    value: 272.0
    unit: Ns/m
  head.BRKWY:
    value: 280.0
    unit: N
  rig.K_f:
    value: 76000.0
    unit: N/m
  rig.m_red:
    value: 5.0
    unit: kg
config:
  frame:
    l1:
      value: 1.64
      unit: m
    l2:
      value: 2.1415
      unit: m
    r1:
      value: 0.823
      unit: m
    r2:
      value: 0.974
      unit: m
    rb:
      value: 0.13
      unit: m
    offst:
      value: 0.5
      unit: m
    theta0:
      value: 0.97
      unit: rad
    m1:
      value: 30.85
      unit: kg
    m2:
      value: 19.1
      unit: kg
    mc:
      value: 7.075
      unit: kg
    mk:
      value: 5.72
      unit: kg
    I1:
      value: 7.305
      unit: kgm^2
    I2:
      value: 7.65
      unit: kgm^2
    K_b:
      value: 65000.0
      unit: N/m
    B_b:
      value: 10.0
      unit: Nms/rad
    B_bc:
      value: 1.0
      unit: Nm
    PRETEN:
      value: 11701.35207530641
      unit: N
  head:
    m_h:
      value: 13.1
      unit: kg
    K_h:
      value: 10250.0
      unit: N/m
    B_h:
      value: 272.0
      unit: Ns/m
    B_hc:
      value: 10.0
      unit: N
    BRKWY:
      value: 280.0
      unit: N
    K_hstf:
      value: 200000.0
      unit: N/m
    w:
      value: 0.001
      unit: m
    B_imp:
      value: 0.0
      unit: Ns/m
  rig:
    K_f:
      value: 76000.0
      unit: N/m
    c_f:
      value: 0.0
      unit: Ns/m
    m_red:
      value: 5.0
      unit: kg
  smoothing:
    head_velocity:
      value: 0.005
      unit: m/s
    frame_rate:
      value: 0.002
      unit: rad/s
    contact:
      value: 0.0001
      unit: m
  environment:
    g:
      value: 9.81
      unit: m/s^2
  operating:
    height:
      value: 2.0
      unit: m
bench:
  rig_drive:
    f_servo_hz: 55.0
    zeta_servo: 0.7
    K_servo_N_per_m: 3000000.0
    m_s_kg: 2.0
    K_s_N_per_m: 500000.0
    c_s_N_s_per_m: 40.0
    K_2_inner_spring_N_per_m: 89622.64150943396
    note: K_s and K_2 in series give rig.K_f; m_s sits between them
  stop_element:
    width_m: 2.0e-05
  link_mode:
    m_l_kg: 3.8
    f_l_hz: 14.3
    zeta_l: 0.05
    note: m_l is taken out of frame.mc (the rigid control-bar mass)
ram_command:
  harmonic_level_db:
    below_5: -55.0
    at_5: -40.0
    6_and_above: -20.0
  h3_over_h2: 0.6
  spread_db: 2.0
  fade_in_s: 1.0
recording:
  lead_in_s: 5.0
  simulation_rate_hz: 2000.0
  sample_rate_hz: 250.0
  duration_s: 4.0
  anti_alias:
    type: butterworth-2
    cutoff_hz: 100.0
  adc_bits: 12
  written_resolution_m: 1.0e-06
  sensors:
    ram_m:
      name: ram LVDT (in the hydraulic unit)
      range_m: 0.05
      noise_m: 1.0e-05
    head_rel_m:
      name: Shavetz LVDT, 5 cm stroke
      range_m: 0.05
      noise_m: 1.5e-05
    frame_m:
      name: Collins DCDT, 10 cm range
      range_m: 0.1
      noise_m: 2.0e-05
runs:
- id: f02
  frequency_hz: 2.0
  actual_frequency_hz: 2.082
  amplitude_m: 0.004
  h2: 0.001461
  phi2: -1.7961
  h3: 0.000876
  phi3: 2.1151
- id: f06
  frequency_hz: 6.0
  actual_frequency_hz: 6.133
  amplitude_m: 0.0015
  h2: 0.099502
  phi2: -0.7966
  h3: 0.059701
  phi3: -2.3096
- id: f10
  frequency_hz: 10.0
  actual_frequency_hz: 10.053
  amplitude_m: 0.0015
  h2: 0.11172
  phi2: -0.0742
  h3: 0.067032
  phi3: 1.0909
- id: f16
  frequency_hz: 16.0
  actual_frequency_hz: 15.833
  amplitude_m: 0.0015
  h2: 0.08115
  phi2: 0.1212
  h3: 0.04869
  phi3: 1.762
