# Beyond Section 5: measurement noise (the paper's Remark 1).  White noise of 0.05 N on
# the load cell (0.1 % of the set point) and 1e-4 rad/s on the roll speeds.  Compare the
# HGDOB discretisations with -p observer.hgdob.discretization:=euler, and eps: see the
# README ("Measurement noise").  Use after paper_scenario.yaml.
/**:
  ros__parameters:
    plant:
      noise:
        tension_std: 0.05
        speed_std: 1.0e-4
        seed: 1
