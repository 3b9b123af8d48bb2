# The simulation scenario of Section 5 of Dang et al. (2021), "Adaptive Control for
# Multi-Shaft with Web Materials Linkage Systems", Inventions 6, 76.
#
# Standard ROS 2 parameter file: every node of the stack reads it
#   ros2 run r2r_control plant --ros-args --params-file config/paper_scenario.yaml
# and so does the in-process simulation (python -m r2r_control.compare).
# Combine it with one of paper_smc_sat.yaml / paper_hgdob.yaml / paper_fuzzy.yaml
# (a later --params-file overrides an earlier one).
#
# Values marked "paper" are Section 5's.  The paper leaves the others out; they are
# chosen from published practice for a PET film, and say where they come from.
/**:
  ros__parameters:
    web:
      youngs_modulus: 2.5e+9      # Pa, paper
      width: 0.3                  # m, paper
      thickness: 50.0e-6          # m, not in paper: a common 50 um PET film
      density: 1390.0             # kg/m^3, not in paper: PET
      span_length: 0.3            # m, paper (L)
      entry_tension: 50.0         # N, T_in of eq. 1; the paper writes T_d there: = set point
      break_tension: 500.0        # N, not in paper: ~1.3 % strain, far above the set point
    unwinder:
      initial_radius: 0.1         # m, paper (R_u0)
      core_radius: 0.04           # m, not in paper: a 3-inch core
      core_inertia: 1.5           # kg m^2, paper (J_u0)
      friction: 2.533e-5          # N m s, paper (b_fu)
      torque_limit: 20.0          # N m, not in paper: 4x the steady torque r_u T_d = 5 N m
    rewinder:
      initial_radius: 0.05        # m, paper (R_r0)
      core_radius: 0.04           # m, not in paper
      core_inertia: 1.0           # kg m^2, paper (J_r0)
      friction: 2.533e-5          # N m s, paper (b_fr)
      torque_limit: 20.0          # N m, not in paper
    loop:
      rate_hz: 1000.0             # Hz, not in paper: a typical drive/PLC loop rate
      duration: 10.0              # s, not in paper
    plant:
      substeps: 1                 # RK4 steps per control period (1: 4e-8 N from 16; README)
      initial_tension: 40.0       # N, not in paper: start 10 N below the set point
      initial_line_speed: 1.0     # m/s, not in paper
      mismatch:                   # true = nominal x scale (the paper's Delta c_i)
        inertia_scale: 1.0
        friction_scale: 1.0
        modulus_scale: 1.0
      noise:
        tension_std: 0.0          # N
        speed_std: 0.0            # rad/s
        seed: 0
    disturbance:                  # paper: d_T = 0.9 sin 3t, d_u = 0.3 sin 3t, d_r = 0.6 sin 3t
      tension:  {amplitude: 0.9, frequency: 3.0, phase: 0.0, offset: 0.0}   # N/s
      unwinder: {amplitude: 0.3, frequency: 3.0, phase: 0.0, offset: 0.0}   # rad/s^2
      rewinder: {amplitude: 0.6, frequency: 3.0, phase: 0.0, offset: 0.0}   # rad/s^2
    setpoint:
      tension:    {times: [0.0], values: [50.0]}   # N, not in paper: ~0.13 % strain
      line_speed: {times: [0.0], values: [1.0]}    # m/s, not in paper
    controller:
      switching: "saturation"     # boundary layer (Section 5); "sign" is eq. 33
      k_T1: 5.0                   # paper
      k_T2: 100.0                 # paper
      k_u1: 5.0                   # paper
      k_u2: 100.0                 # paper
      k_r1: 5.0                   # paper
      k_r2: 100.0                 # paper
      boundary_layer:             # not in paper: 10 x the quasi-sliding band k_1 / rate
        tension: 0.05             # N
        unwinder: 0.05            # rad/s
        rewinder: 0.05            # rad/s
    observer:                     # observer.type is chosen by the paper_*.yaml overlays
      hgdob:
        discretization: "exact"
        eps_tension: 0.001        # s, paper
        eps_unwinder: 0.001       # s, paper
        eps_rewinder: 0.001       # s, paper
      fuzzy:                      # not in paper: design documented in the README
        rules: 7
        sigma_tension: 5.0e+4
        sigma_unwinder: 5.0e+4
        sigma_rewinder: 5.0e+4
        range_tension: 0.5        # N
        range_unwinder: 0.01      # rad/s
        range_rewinder: 0.01      # rad/s
        bound_tension: 100.0      # N/s
        bound_unwinder: 20.0      # rad/s^2
        bound_rewinder: 20.0      # rad/s^2
        leakage: 0.0              # 1/s
