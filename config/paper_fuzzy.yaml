# Section 5, case II: SMC with the adaptive fuzzy disturbance observer (eqs. 70-79).
/**:
  ros__parameters:
    observer:
      type: "fuzzy"
    controller:
      switching: "saturation"
