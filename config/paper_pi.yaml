# The conventional industrial baseline next to the SMC family: cascaded PI with inertia,
# friction and tension feed-forward and anti-windup (core/controllers/pi.py), tuned with
# the SMC's linear gains as bandwidths (kp = 100 1/s, ki = kp^2/4).  No observer.
/**:
  ros__parameters:
    observer:
      type: "none"
    controller:
      type: "pi"
