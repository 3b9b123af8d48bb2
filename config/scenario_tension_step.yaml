# Beyond Section 5: a tension set-point step 50 N -> 60 N at t = 3 s (over 10 ms), and back
# to 50 N at t = 7 s.  Use after paper_scenario.yaml:
#   python -m r2r_control.compare --params-file config/paper_scenario.yaml --params-file config/scenario_tension_step.yaml
/**:
  ros__parameters:
    plant:
      initial_tension: 50.0
    setpoint:
      tension: {times: [0.0, 3.0, 3.01, 7.0, 7.01], values: [50.0, 50.0, 60.0, 60.0, 50.0]}
