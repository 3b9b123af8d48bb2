# Beyond Section 5: line speed ramp 1 -> 2 m/s between 2 s and 4 s (0.5 m/s^2), then
# back down to 1 m/s between 6 s and 8 s.  Use after paper_scenario.yaml.
/**:
  ros__parameters:
    setpoint:
      line_speed: {times: [0.0, 2.0, 4.0, 6.0, 8.0], values: [1.0, 1.0, 2.0, 2.0, 1.0]}
