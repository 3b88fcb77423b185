# Vehicle parameters of the half-full tank car on two Y25 bogies
# (Feizi & Rezvani 2014, parameter table p. 350-351 and nomenclature).
#
# Every entry: value (SI), unit, kind (validation class), provenance:
#   paper       -> `source` names the table / equation;
#   assumption  -> `reason` says why and where the value comes from;
#   derived     -> `formula`; the loader recomputes it (the value here is the
#                  result for this preset, kept for reading and checked by tests).
# Kinds: mass, inertia, length (> 0); stiffness, damping, creep (>= 0);
# signed_length (any sign); fraction (0, 1); angle (0, pi/2); ratio, density,
# acceleration, force (> 0); switch (0 or 1).
#
# Fill level: `fill` is the liquid volume fraction. At the preset fill the
# printed l_p and m_p are used as they are; any other fill recomputes l_p, m_p
# and the fixed liquid mass from tank_radius, tank_length and liquid_density
# with the slosh table (tankcar_sim.vehicle.slosh), and shifts m_c by the change of the
# fixed liquid mass (see docs/model.md, "Fill level").
schema: tankcar_vehicle/1
parameters:
  # --- masses and inertias -------------------------------------------------
  m_w: {value: 1300.0, unit: kg, kind: mass, provenance: paper, source: "parameter table: wheelset mass"}
  m_t: {value: 2200.0, unit: kg, kind: mass, provenance: paper, source: "parameter table: bogie frame mass"}
  m_c:
    value: 31000.0
    unit: kg
    kind: mass
    provenance: assumption
    reason: >-
      Table entry is garbled ("3 1e/ kg"); read as 3.1e4 kg "car body and fixed
      fluid mass" (nomenclature m_C). Consistent with a ~17 t empty tank body
      plus the ~14 t of liquid that does not slosh at half fill.
  I_wx: {value: 688.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: wheelset roll inertia (unused: wheelsets have no roll DOF)"}
  I_wy: {value: 100.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: wheelset spin inertia (gyroscopic yaw term)"}
  I_wz: {value: 688.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: wheelset yaw inertia"}
  I_tx: {value: 1995.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: bogie frame roll inertia"}
  I_tz: {value: 2850.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: bogie frame yaw inertia"}
  I_cx: {value: 37000.0, unit: kg m^2, kind: inertia, provenance: paper, source: "parameter table: car body (and fixed fluid) roll inertia"}
  I_cy:
    value: 420000.0
    unit: kg m^2
    kind: inertia
    provenance: assumption
    reason: >-
      Missing in the extracted table. Uniform-box estimate m_c (L^2 + H^2) / 12
      with L = 12.5 m (tank length) and H = 2.6 m (tank diameter): 31000 *
      (156.25 + 6.76) / 12 = 4.2e5 kg m^2.
  I_cz:
    value: 29800.0
    unit: kg m^2
    kind: inertia
    provenance: paper
    source: "parameter table: car body yaw inertia 2.98e4 kg m^2"
    flag: >-
      About 10x lower than a 12.5 m, 31 t body has (m L^2 / 12 ~ 4e5 kg m^2);
      kept as printed for the paper preset. Override with --set I_cz=4.0e5 for
      a realistic body.
  # --- geometry --------------------------------------------------------------
  r0: {value: 0.42, unit: m, kind: length, provenance: paper, source: "parameter table: wheel (rolling) radius r_0 (a new Y25 wheel is 0.46 m)"}
  a: {value: 0.7175, unit: m, kind: length, provenance: paper, source: "parameter table: half track gauge"}
  b1: {value: 1.0, unit: m, kind: length, provenance: paper, source: "parameter table: half lateral arm of primary longitudinal and vertical springs / dampers"}
  b2: {value: 1.18, unit: m, kind: length, provenance: paper, source: "parameter table: half lateral arm of side-bearer (secondary) longitudinal and vertical springs; also the jack arm (Sec. 4, Eq. 22)"}
  b3: {value: 1.4, unit: m, kind: length, provenance: paper, source: "parameter table: half lateral arm of side-bearer longitudinal and vertical dampers"}
  L1: {value: 1.28, unit: m, kind: length, provenance: paper, source: "parameter table: half longitudinal arm of primary lateral springs (Eqs. 4, 14)"}
  L2: {value: 1.5, unit: m, kind: length, provenance: paper, source: "parameter table: half longitudinal arm of primary lateral dampers (Eqs. 4, 14)"}
  L_c: {value: 4.2, unit: m, kind: length, provenance: paper, source: "parameter table: longitudinal distance car body centre to bogie centre (half bogie-centre spacing)"}
  h_T: {value: 0.47, unit: m, kind: length, provenance: paper, source: "parameter table: height of side bearers / bogie frame centre of mass above the wheelset axis"}
  h_c:
    value: 1.4
    unit: m
    kind: length
    provenance: assumption
    reason: >-
      Missing in the extracted table. Height of the car body (and fixed liquid)
      centre of mass above the wheelset axis: tank axis ~2.35 m above rail,
      body centre of mass ~0.5 m below it (underframe and half-depth liquid),
      minus r0 = 0.42 m -> 1.4 m.
  h_i:
    value: 0.5
    unit: m
    kind: signed_length
    provenance: assumption
    reason: >-
      Missing in the extracted table. Height of the pendulum pivot (tank axis,
      see slosh.py) above the car body centre of mass, signed, positive up;
      estimate as for h_c (shell on the axis, underframe ~1.2 m and half-depth
      fixed liquid ~0.55 m below it). Eq. (25) prints +m_p h_i l_p, i.e. the
      opposite sign convention (docs/model.md).
  semi_wheelbase:
    value: 0.9
    unit: m
    kind: length
    provenance: assumption
    reason: >-
      Not in the table. Y25 wheelbase 1.80 m (paper Sec. 2.1, paper-notes.md).
      Sets the axle positions (track input delays) and the curving kinematics;
      the printed arms L1, L2 keep setting the primary lateral spring/damper
      yaw moments.
  tank_radius:
    value: 1.287
    unit: m
    kind: length
    provenance: assumption
    reason: >-
      Not in the paper. l_p = 0.95 m at half fill with l_p / R = 0.738
      (slosh table) gives R = 1.287 m; 65 m^3 (Sec. 2.1) then needs L = 12.5 m.
  tank_length:
    value: 12.5
    unit: m
    kind: length
    provenance: assumption
    reason: "65 m^3 tank (Sec. 2.1) of radius 1.287 m: 65 / (pi 1.287^2) = 12.49 m"
  liquid_density: {value: 1000.0, unit: kg/m^3, kind: density, provenance: assumption, reason: "water; m_p = 18304.6 kg at half fill matches water in the 65 m^3 tank within 1.1 %"}
  fill: {value: 0.5, unit: '-', kind: fraction, provenance: paper, source: "Sec. 2.6.1: tank half full"}
  # --- slosh pendulum (half fill) -------------------------------------------
  l_p: {value: 0.95, unit: m, kind: length, provenance: paper, source: "parameter table: pendulum length for 50 % fill"}
  m_p: {value: 18304.6, unit: kg, kind: mass, provenance: paper, source: "parameter table: pendulum mass for 50 % fill"}
  I_p:
    value: 16519.9015
    unit: kg m^2
    kind: inertia
    provenance: derived
    formula: "m_p * l_p**2"
    reason: >-
      Eq. (25) I_p is the inertia about the pivot; a point mass at l_p gives the
      slosh frequency sqrt(g / l_p) / 2 pi = 0.51 Hz. Missing in the table.
  m_fixed:
    value: 14218.1292627
    unit: kg
    kind: mass
    provenance: derived
    formula: "liquid_density * fill * pi * tank_radius**2 * tank_length - m_p"
    reason: "liquid that moves with the tank (included in m_c at the preset fill)"
  # --- suspension -------------------------------------------------------------
  K_px: {value: 1.4e6, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: primary longitudinal stiffness (per axle box)"}
  K_py: {value: 1.4e6, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: primary lateral stiffness (per axle box)"}
  K_pz: {value: 1.0e6, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: primary vertical stiffness (per axle box)"}
  C_px:
    value: 329210.625
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: >-
      Missing in the table. Same equivalent-viscous linearisation of the Lenoir
      friction damper as C_pz: C = 4 F_D / (pi omega X); C_pz = 526737 N s/m
      with F_D,z = 4.0 kN (Table 1) implies omega X = 9.67 mm/s, so
      C_px = C_pz F_D,x / F_D,z = 526737 * 2.5 / 4.0.
  C_py:
    value: 658421.25
    unit: N s/m
    kind: damping
    provenance: assumption
    reason: "As C_px with F_D,y = 5.0 kN (Table 1): C_py = 526737 * 5.0 / 4.0 (Eq. 11 prints C_px where C_py belongs)"
  C_pz: {value: 526737.0, unit: N s/m, kind: damping, provenance: paper, source: "parameter table: primary vertical damping (per axle box)"}
  K_sx: {value: 1.0e5, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: side-bearer longitudinal stiffness (per side bearer)"}
  K_sy: {value: 1.0e5, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: side-bearer lateral stiffness (per side bearer)"}
  K_sz: {value: 5.7e5, unit: N/m, kind: stiffness, provenance: paper, source: "parameter table: side-bearer vertical stiffness (per side bearer)"}
  C_sx: {value: 0.0, unit: N s/m, kind: damping, provenance: paper, source: "parameter table: side-bearer longitudinal damping"}
  C_sy: {value: 0.0, unit: N s/m, kind: damping, provenance: paper, source: "parameter table: side-bearer lateral damping"}
  C_sz: {value: 1000.0, unit: N s/m, kind: damping, provenance: paper, source: "parameter table: side-bearer vertical damping"}
  # --- wheel-rail contact --------------------------------------------------
  conicity: {value: 0.05, unit: '-', kind: ratio, provenance: paper, source: "parameter table: wheel conicity lambda (Eq. 3)"}
  f11: {value: 2.212e6, unit: N, kind: creep, provenance: paper, source: "parameter table: lateral creep coefficient"}
  f12:
    value: 3120.0
    unit: N m
    kind: creep
    provenance: paper
    source: "parameter table: lateral/spin creep coefficient (printed N m^2; a lateral/spin coefficient is N m)"
    flag: "Kalker theory gives ~5-7x larger coefficients for this wheel load; paper value kept"
  f22:
    value: 16.0
    unit: N m^2
    kind: creep
    provenance: paper
    source: "parameter table: spin creep coefficient (printed N; a spin coefficient is N m^2)"
    flag: "reads like an f33-type spin coefficient; kept as printed (negligible effect)"
  f33: {value: 2.563e6, unit: N, kind: creep, provenance: paper, source: "parameter table: longitudinal creep coefficient"}
  mu: {value: 0.2, unit: '-', kind: ratio, provenance: paper, source: "parameter table: coefficient of friction"}
  flange_clearance: {value: 0.00923, unit: m, kind: length, provenance: paper, source: "parameter table: flange clearance d"}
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
    value: 1
    unit: '-'
    kind: count
    provenance: assumption
    reason: >-
      Sub-steps of the 1 ms plant step for the nonlinear contact (second-order
      exponential Runge-Kutta ETD2RK, Cox & Matthews 2002; docs/model.md Sec. 14):
      on the paper run (68 s, passive, seed 0) the peaks of the flange forces,
      Y/Q and rail-relative lateral displacements change 0.14 % from 1 to 2
      sub-steps (0.06 % from 2 to 4), below the 1 % of the convergence study
      (tests/sim/test_sim_contact.py), so one sub-step per 1 ms step.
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
  flange_angle:
    value: 1.1344640137963142
    unit: rad
    kind: angle
    provenance: paper
    source: "Sec. 7: flange contact angle 65 deg (Nadal, Eq. 38)"
  yq_limit:
    value: 0.8
    unit: '-'
    kind: ratio
    provenance: paper
    source: >-
      Sec. 7: derailment limit Y/Q = 0.8 (Nadal with beta = 65 deg, mu = 0.5
      gives 0.794; EN 14363 uses 0.8 for R >= 250 m)
  # --- loads --------------------------------------------------------------
  g: {value: 9.81, unit: m/s^2, kind: acceleration, provenance: assumption, reason: "standard gravity, as the paper's Eq. (1)-(25) use g"}
  W_ext:
    value: 131710.5315
    unit: N
    kind: force
    provenance: derived
    formula: "g * (m_c + m_p + 2 * m_t) / 4"
    reason: >-
      External (sprung) load per wheelset, Eq. (1), (6): car body, fixed
      and sloshing liquid and both bogie frames shared by four wheelsets.
  # --- model options ----------------------------------------------------------
  curving_kinematics:
    value: 0
    unit: '-'
    kind: switch
    provenance: paper
    source: >-
      Eqs. (4), (5), (11), (14), (24) have no curvature terms: every suspension
      element sees the track as locally straight (bodies radial), curvature
      acts only through creep and centrifugal terms. 0 reproduces that.
    flag: >-
      1 adds the rigid-bogie curving geometry (chord offsets -x^2 kappa / 2 and
      the track tangent rotation x kappa between bodies). With the paper's
      primary yaw stiffness and conicity 0.05 the leading wheelsets then need
      ~21 mm of lateral offset on R = 700 m (> flange clearance 9.23 mm), i.e.
      flange contact outside the linear model; see docs/model.md.
  # --- credible-car extensions (issue 17), all off in the paper preset ---------
  creep_from_hertz:
    value: 0
    unit: '-'
    kind: switch
    provenance: paper
    source: >-
      parameter table: f11, f12, f22, f33 printed; 0 keeps them (they are 4.5-8x
      below Hertz-Kalker for this wheel load, docs/model.md Sec. 15). 1 computes
      them from the Hertz contact and Kalker's table (vehicle/creep.py).
  rail_head_radius:
    value: 0.3
    unit: m
    kind: length
    provenance: assumption
    reason: >-
      Not in the paper; unused while creep_from_hertz = 0. UIC60 rail head
      crown radius 300 mm (EN 13674-1 profile 60E1: 300 / 80 / 13 mm radii).
  youngs_modulus:
    value: 2.1e11
    unit: Pa
    kind: modulus
    provenance: assumption
    reason: "Not in the paper; unused while creep_from_hertz = 0. Wheel and rail steel, E = 210 GPa."
  poisson_ratio:
    value: 0.3
    unit: '-'
    kind: poisson
    provenance: assumption
    reason: "Not in the paper; unused while creep_from_hertz = 0. Steel, nu = 0.3."
  centre_pivot:
    value: 0
    unit: '-'
    kind: switch
    provenance: paper
    source: >-
      Eqs. (11), (20), (24): body and bogies are joined by the side bearers
      only (K_sy, K_sx); the paper's model has no centre pivot. 0 reproduces it
      (no pivot elements are built).
  K_pivot_y:
    value: 0.0
    unit: N/m
    kind: stiffness
    provenance: paper
    source: "no centre pivot in the paper's model (unused while centre_pivot = 0)"
  C_pivot_y:
    value: 0.0
    unit: N s/m
    kind: damping
    provenance: paper
    source: "no centre pivot in the paper's model (unused while centre_pivot = 0)"
  C_pivot_yaw:
    value: 0.0
    unit: N m s/rad
    kind: damping
    provenance: paper
    source: "no centre pivot in the paper's model (unused while centre_pivot = 0)"
