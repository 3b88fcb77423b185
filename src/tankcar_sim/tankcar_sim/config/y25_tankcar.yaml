# A physically credible tank car on two Y25 bogies beside the paper's printed one
# (issue 17; docs/model.md Sec. 15). Same body, tank, fill and masses as
# paper_tankcar.yaml; changed, each with its source: creep coefficients from
# Hertz + Kalker (computed by the loader from the wheel load, so they follow the
# fill), an equivalent conicity for S1002 / UIC60 1:40, the centre pivot
# (centre_pivot = 1 adds the centre-bowl lateral spring/damper and yaw friction
# damper to the model's structure), a realistic body yaw inertia, the axle-box
# arms of the primary, curving kinematics on, and Lenoir-friction-consistent
# primary damping. Every other value is the paper preset's, with its provenance.
# Select with `tankcar ... --vehicle y25` (or --params this file).
schema: tankcar_vehicle/1
parameters:
  m_w:
    value: 1300.0
    unit: kg
    kind: mass
    provenance: paper
    source: 'parameter table: wheelset mass'
  m_t:
    value: 2200.0
    unit: kg
    kind: mass
    provenance: paper
    source: 'parameter table: bogie frame mass'
  m_c:
    value: 31000.0
    unit: kg
    kind: mass
    provenance: assumption
    reason: Table entry is garbled ("3 1e/ kg"); read as 3.1e4 kg "car body and fixed fluid mass" (nomenclature
      m_C). Consistent with a ~17 t empty tank body plus the ~14 t of liquid that does not slosh at half
      fill.
  I_wx:
    value: 688.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: wheelset roll inertia (unused: wheelsets have no roll DOF)'
  I_wy:
    value: 100.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: wheelset spin inertia (gyroscopic yaw term)'
  I_wz:
    value: 688.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: wheelset yaw inertia'
  I_tx:
    value: 1995.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: bogie frame roll inertia'
  I_tz:
    value: 2850.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: bogie frame yaw inertia'
  I_cx:
    value: 37000.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: 'parameter table: car body (and fixed fluid) roll inertia'
  I_cy:
    value: 420000.0
    unit: kg m^2
    kind: inertia
    provenance: assumption
    reason: 'Missing in the extracted table. Uniform-box estimate m_c (L^2 + H^2) / 12 with L = 12.5 m
      (tank length) and H = 2.6 m (tank diameter): 31000 * (156.25 + 6.76) / 12 = 4.2e5 kg m^2.'
  I_cz:
    value: 421109.2
    unit: kg m^2
    kind: inertia
    provenance: assumption
    reason: 'Uniform-box yaw inertia of the body and fixed liquid, m_c (L^2 + W^2) / 12 with m_c = 31000
      kg, L = 12.5 m (tank length), W = 2.6 m (tank diameter): 4.21e5 kg m^2, 14x the printed 2.98e4 (paper-notes.md:
      m L^2/12 ~ 3.7e5 for a 12 m, 31 t body); the same box as I_cy. The sloshing mass has no yaw DOF
      in the model.'
  r0:
    value: 0.42
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: wheel (rolling) radius r_0 (a new Y25 wheel is 0.46 m)'
  a:
    value: 0.7175
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: half track gauge'
  b1:
    value: 1.0
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: half lateral arm of primary longitudinal and vertical springs / dampers'
  b2:
    value: 1.18
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: half lateral arm of side-bearer (secondary) longitudinal and vertical springs;
      also the jack arm (Sec. 4, Eq. 22)'
  b3:
    value: 1.4
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: half lateral arm of side-bearer longitudinal and vertical dampers'
  L1:
    value: 0.9
    unit: m
    kind: length
    provenance: assumption
    reason: Y25 primary springs and Lenoir dampers sit at the axle boxes, x = +-0.9 m from the bogie centre
      (wheelbase 1.80 m, paper Sec. 2.1); the paper table prints 1.28 / 1.5 m
  L2:
    value: 0.9
    unit: m
    kind: length
    provenance: assumption
    reason: Y25 primary springs and Lenoir dampers sit at the axle boxes, x = +-0.9 m from the bogie centre
      (wheelbase 1.80 m, paper Sec. 2.1); the paper table prints 1.28 / 1.5 m
  L_c:
    value: 4.2
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: longitudinal distance car body centre to bogie centre (half bogie-centre
      spacing)'
  h_T:
    value: 0.47
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: height of side bearers / bogie frame centre of mass above the wheelset axis'
  h_c:
    value: 1.4
    unit: m
    kind: length
    provenance: assumption
    reason: 'Missing in the extracted table. Height of the car body (and fixed liquid) centre of mass
      above the wheelset axis: tank axis ~2.35 m above rail, body centre of mass ~0.5 m below it (underframe
      and half-depth liquid), minus r0 = 0.42 m -> 1.4 m.'
  h_i:
    value: 0.5
    unit: m
    kind: signed_length
    provenance: assumption
    reason: Missing in the extracted table. Height of the pendulum pivot (tank axis, see slosh.py) above
      the car body centre of mass, signed, positive up; estimate as for h_c (shell on the axis, underframe
      ~1.2 m and half-depth fixed liquid ~0.55 m below it). Eq. (25) prints +m_p h_i l_p, i.e. the opposite
      sign convention (docs/model.md).
  semi_wheelbase:
    value: 0.9
    unit: m
    kind: length
    provenance: assumption
    reason: Not in the table. Y25 wheelbase 1.80 m (paper Sec. 2.1, paper-notes.md). Sets the axle positions
      (track input delays) and the curving kinematics; the printed arms L1, L2 keep setting the primary
      lateral spring/damper yaw moments.
  tank_radius:
    value: 1.287
    unit: m
    kind: length
    provenance: assumption
    reason: Not in the paper. l_p = 0.95 m at half fill with l_p / R = 0.738 (slosh table) gives R = 1.287
      m; 65 m^3 (Sec. 2.1) then needs L = 12.5 m.
  tank_length:
    value: 12.5
    unit: m
    kind: length
    provenance: assumption
    reason: '65 m^3 tank (Sec. 2.1) of radius 1.287 m: 65 / (pi 1.287^2) = 12.49 m'
  liquid_density:
    value: 1000.0
    unit: kg/m^3
    kind: density
    provenance: assumption
    reason: water; m_p = 18304.6 kg at half fill matches water in the 65 m^3 tank within 1.1 %
  fill:
    value: 0.5
    unit: '-'
    kind: fraction
    provenance: paper
    source: 'Sec. 2.6.1: tank half full'
  l_p:
    value: 0.95
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: pendulum length for 50 % fill'
  m_p:
    value: 18304.6
    unit: kg
    kind: mass
    provenance: paper
    source: 'parameter table: pendulum mass for 50 % fill'
  I_p:
    value: 16519.9015
    unit: kg m^2
    kind: inertia
    provenance: derived
    formula: m_p * l_p**2
    reason: Eq. (25) I_p is the inertia about the pivot; a point mass at l_p gives the slosh frequency
      sqrt(g / l_p) / 2 pi = 0.51 Hz. Missing in the table.
  m_fixed:
    value: 14218.1292627
    unit: kg
    kind: mass
    provenance: derived
    formula: liquid_density * fill * pi * tank_radius**2 * tank_length - m_p
    reason: liquid that moves with the tank (included in m_c at the preset fill)
  K_px:
    value: 1.4e6
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: primary longitudinal stiffness (per axle box)'
  K_py:
    value: 1.4e6
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: primary lateral stiffness (per axle box)'
  K_pz:
    value: 1.0e6
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: primary vertical stiffness (per axle box)'
  C_px:
    value: 31831.0
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: 'Lenoir friction damper, F_D,x = 2.5 kN (paper Table 1, Molatefi 2006), linearised by equal
      energy per cycle (harmonic balance, Tan & Rogers 1995, the paper''s Sec. 2.2 method): C = 4 F_D
      / (pi v), v = omega X = 0.1 m/s the velocity amplitude across the primary on class-3 track at 40
      km/h (e.g. 5 mm at 3 Hz). The printed C_pz = 526737 N s/m implies v = 9.7 mm/s and gives ~38 kN
      in the run where a friction damper cannot exceed ~F_D.'
  C_py:
    value: 63662.0
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: 'Lenoir friction damper, F_D,y = 5 kN (paper Table 1, Molatefi 2006), linearised by equal
      energy per cycle (harmonic balance, Tan & Rogers 1995, the paper''s Sec. 2.2 method): C = 4 F_D
      / (pi v), v = omega X = 0.1 m/s the velocity amplitude across the primary on class-3 track at 40
      km/h (e.g. 5 mm at 3 Hz). The printed C_pz = 526737 N s/m implies v = 9.7 mm/s and gives ~38 kN
      in the run where a friction damper cannot exceed ~F_D.'
  C_pz:
    value: 50929.6
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: 'Lenoir friction damper, F_D,z = 4 kN (paper Table 1, Molatefi 2006), linearised by equal
      energy per cycle (harmonic balance, Tan & Rogers 1995, the paper''s Sec. 2.2 method): C = 4 F_D
      / (pi v), v = omega X = 0.1 m/s the velocity amplitude across the primary on class-3 track at 40
      km/h (e.g. 5 mm at 3 Hz). The printed C_pz = 526737 N s/m implies v = 9.7 mm/s and gives ~38 kN
      in the run where a friction damper cannot exceed ~F_D.'
  K_sx:
    value: 1.0e5
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: side-bearer longitudinal stiffness (per side bearer)'
  K_sy:
    value: 1.0e5
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: side-bearer lateral stiffness (per side bearer)'
  K_sz:
    value: 5.7e5
    unit: N/m
    kind: stiffness
    provenance: paper
    source: 'parameter table: side-bearer vertical stiffness (per side bearer)'
  C_sx:
    value: 0.0
    unit: N s/m
    kind: damping
    provenance: paper
    source: 'parameter table: side-bearer longitudinal damping'
  C_sy:
    value: 0.0
    unit: N s/m
    kind: damping
    provenance: paper
    source: 'parameter table: side-bearer lateral damping'
  C_sz:
    value: 1000.0
    unit: N s/m
    kind: damping
    provenance: paper
    source: 'parameter table: side-bearer vertical damping'
  conicity:
    value: 0.15
    unit: '-'
    kind: ratio
    provenance: assumption
    reason: 'equivalent conicity of new S1002 wheels on UIC60 (60E1) rails inclined 1:40, standard gauge
      1435 mm, at small amplitude (y ~ 2-3 mm): 0.15-0.2 (the range issue 17 gives; UIC 519 (2004) defines
      the calculation); the lower end taken. Not computed from the profiles here (the model has no profile
      geometry) and not checked against a printed table: an assumption. The paper prints 0.05.'
  f11:
    value: 9929000.0
    unit: N
    kind: creep
    provenance: derived
    formula: 'creep.creep_coefficients(Q_0, r0, rail_head_radius, youngs_modulus, poisson_ratio): lateral,
      Kalker f22 = G a b C22'
    reason: Hertz ellipse for the static wheel load Q_0 = (W_ext + m_w g)/2 of the fill, Kalker (1967)
      coefficient table; recomputed by the loader (the value here is the result at fill 0.5, checked by
      a test)
  f12:
    value: 23978.6
    unit: N m
    kind: creep
    provenance: derived
    formula: 'creep.creep_coefficients(Q_0, r0, rail_head_radius, youngs_modulus, poisson_ratio): lateral/spin,
      Kalker f23 = G (ab)^1.5 C23'
    reason: Hertz ellipse for the static wheel load Q_0 = (W_ext + m_w g)/2 of the fill, Kalker (1967)
      coefficient table; recomputed by the loader (the value here is the result at fill 0.5, checked by
      a test)
  f22:
    value: 75.2422
    unit: N m^2
    kind: creep
    provenance: derived
    formula: 'creep.creep_coefficients(Q_0, r0, rail_head_radius, youngs_modulus, poisson_ratio): spin,
      Kalker f33 = G (ab)^2 C33'
    reason: Hertz ellipse for the static wheel load Q_0 = (W_ext + m_w g)/2 of the fill, Kalker (1967)
      coefficient table; recomputed by the loader (the value here is the result at fill 0.5, checked by
      a test)
  f33:
    value: 11151900.0
    unit: N
    kind: creep
    provenance: derived
    formula: 'creep.creep_coefficients(Q_0, r0, rail_head_radius, youngs_modulus, poisson_ratio): longitudinal,
      Kalker f11 = G a b C11'
    reason: Hertz ellipse for the static wheel load Q_0 = (W_ext + m_w g)/2 of the fill, Kalker (1967)
      coefficient table; recomputed by the loader (the value here is the result at fill 0.5, checked by
      a test)
  mu:
    value: 0.2
    unit: '-'
    kind: ratio
    provenance: paper
    source: 'parameter table: coefficient of friction'
  flange_clearance:
    value: 0.00923
    unit: m
    kind: length
    provenance: paper
    source: 'parameter table: flange clearance d'
  flange_angle:
    value: 1.1344640137963142
    unit: rad
    kind: angle
    provenance: paper
    source: 'Sec. 7: flange contact angle 65 deg (Nadal, Eq. 38)'
  yq_limit:
    value: 0.8
    unit: '-'
    kind: ratio
    provenance: paper
    source: 'Sec. 7: derailment limit Y/Q = 0.8 (Nadal with beta = 65 deg, mu = 0.5 gives 0.794; EN 14363
      uses 0.8 for R >= 250 m)'
  g:
    value: 9.81
    unit: m/s^2
    kind: acceleration
    provenance: assumption
    reason: standard gravity, as the paper's Eq. (1)-(25) use g
  W_ext:
    value: 131710.5315
    unit: N
    kind: force
    provenance: derived
    formula: g * (m_c + m_p + 2 * m_t) / 4
    reason: 'External (sprung) load per wheelset, Eq. (1), (6): car body, fixed and sloshing liquid and
      both bogie frames shared by four wheelsets.'
  curving_kinematics:
    value: 1
    unit: '-'
    kind: switch
    provenance: assumption
    reason: 'rigid-bogie curving geometry on (chord offsets, track tangent rotation between bodies; docs/model.md
      Sec. 4.3): a real bogie on R = 700 m has it.'
  creep_from_hertz:
    value: 1
    unit: '-'
    kind: switch
    provenance: assumption
    reason: f11 .. f33 computed from Hertz and Kalker (vehicle/creep.py) instead of the paper's printed
      values, which are 4.5-8x low for this wheel load
  rail_head_radius:
    value: 0.3
    unit: m
    kind: length
    provenance: assumption
    reason: 'Not in the paper; unused while creep_from_hertz = 0. UIC60 rail head crown radius 300 mm
      (EN 13674-1 profile 60E1: 300 / 80 / 13 mm radii).'
  youngs_modulus:
    value: 2.1e11
    unit: Pa
    kind: modulus
    provenance: assumption
    reason: Not in the paper; unused while creep_from_hertz = 0. Wheel and rail steel, E = 210 GPa.
  poisson_ratio:
    value: 0.3
    unit: '-'
    kind: poisson
    provenance: assumption
    reason: Not in the paper; unused while creep_from_hertz = 0. Steel, nu = 0.3.
  centre_pivot:
    value: 1
    unit: '-'
    kind: switch
    provenance: assumption
    reason: a Y25 body rests on a centre bowl (laterally almost rigid, friction in yaw) with side bearers
      for roll (paper-notes.md, Y25 bogie facts)
  K_pivot_y:
    value: 20000000.0
    unit: N/m
    kind: stiffness
    provenance: assumption
    reason: 'centre bowl lateral stiffness per bogie: "almost rigid" (the bowl rim; contact stiffness
      of a steel bowl is higher still). 2e7 N/m puts the body-on-pivot lateral mode at ~3.4 Hz, 100x the
      side bearers'' 2 K_sy. Sensitivity of the passive critical speed: 115.1 km/h at 1e8, 117.9 at 2e7,
      none below 200 km/h at 1e7 (docs/model.md Sec. 15)'
  C_pivot_y:
    value: 100000.0
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: friction in the centre bowl, linearised; sets the damping of the stiff pivot mode only (zeta
      ~ 0.1)
  C_pivot_yaw:
    value: 1313123.0
    unit: N m s/rad
    kind: damping
    provenance: assumption
    reason: 'friction-equivalent yaw damping of centre bowl and side bearers per bogie: friction torque
      M_f = X 2a+ 2Q_0 = 0.05 x 1.8 m x 144 kN = 12.96 kN m (bogie rotational resistance X = 0.05, half
      the EN 14363 / UIC 530-2 limit 0.1 for wagons), linearised C = 4 M_f / (pi omega Theta) at a relative
      yaw of 1 mrad at 2 Hz (omega Theta = 0.0126 rad/s)'
  # Wheel-rail contact model: the same as the paper preset (docs/model.md Sec. 14).
  contact:
    value: nonlinear
    unit: '-'
    kind: choice
    choices: [linear, nonlinear]
    provenance: assumption
    reason: >-
      The paper's linear tread model (Eqs. 1-3) is stated for R >= 700 m and
      no flange contact, yet on its own class-3 track the wheelsets of the
      linear model leave the clearance d for ~45 % of the run (issue 16).
      'nonlinear' (default) adds flange contact (lateral deadband spring and
      damper to the actual rail, flange_stiffness / flange_damping) and
      creep-force saturation (Shen, Hedrick & Elkins 1983 with the
      Johnson-Vermeulen law, friction mu and the instantaneous wheel load) as
      a correction to the linear creep forces (tankcar_sim.vehicle.contact,
      docs/model.md Sec. 14); 'linear' is the paper's model exactly.
  contact_substeps:
    value: 2
    unit: '-'
    kind: count
    provenance: assumption
    reason: >-
      Sub-steps of the 1 ms plant step for the nonlinear contact (second-order
      exponential Runge-Kutta ETD2RK, Cox & Matthews 2002; docs/model.md Sec. 14):
      with the stiffer Kalker creep (f11 4.5 times the paper's) and centre
      pivot the flange-force peaks of the paper run (68 s, passive, seed 0)
      change 2.0 % from 1 to 2 sub-steps but 0.56 % from 2 to 4, so two
      sub-steps per 1 ms step pass the 1 % of the convergence study
      (tests/sim/test_sim_contact.py).
      Unused with contact: linear.
  flange_stiffness:
    value: 1.823e7
    unit: N/m
    kind: stiffness
    provenance: assumption
    reason: >-
      Not in the paper. Lateral flange/rail stiffness of the stiff deadband
      spring used for flange contact in wheelset and bogie hunting models:
      k0 = 1.823e7 N/m beyond the clearance (Cooperrider 1972, J. Eng. Ind.
      94; used by Knudsen, Feldberg & True 1991, Phil. Trans. R. Soc. A 338,
      and in Iwnicki (ed.) 2006, Handbook of Railway Vehicle Dynamics, ch. on
      stability); Garg & Dukkipati (1984) model flange contact the same way
      (a lateral rail spring of order 1.5e7 N/m). Per wheelset, acting on the
      wheelset centre.
  flange_damping:
    value: 1.0e5
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: >-
      Not in the paper, and Cooperrider's flange spring is undamped. Order of
      the lateral rail/fastening damping of vehicle-track models (Zhai,
      Vehicle-Track Coupled Dynamics, rail-pad lateral damping ~5e4 N s/m per
      fastening, two to three fastenings under a contact): damping ratio
      c / (2 sqrt(k m_w)) = 0.32 of the wheelset on the flange spring, so a
      flange impact does not ring; active only in contact and never pulls the
      wheel towards the rail.
