# Section 5 baseline: SMC with the saturation function, no disturbance observer.
# Use after paper_scenario.yaml:  --params-file config/paper_scenario.yaml --params-file config/paper_smc_sat.yaml
/**:
  ros__parameters:
    observer:
      type: "none"
    controller:
      switching: "saturation"
