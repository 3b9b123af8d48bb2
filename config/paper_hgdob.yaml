# Section 5, case I: SMC with the high-gain disturbance observer (eqs. 53-56, 60-62).
# The switching function is the same boundary layer as the baseline, so the comparison
# isolates the effect of compensation (sgn at a 1 kHz sample rate chatters: README).
/**:
  ros__parameters:
    observer:
      type: "hgdob"
    controller:
      switching: "saturation"
