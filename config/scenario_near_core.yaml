# Beyond Section 5: the unwinder runs close to its core.  It starts at 42 mm over a 40 mm
# core; at 1 m/s it reaches the core after pi (R0^2 - Rc^2) / (a v) = 10.3 s, so the run
# ends with "unwinder reached its core" just after the 10 s of the scenario if the
# duration is raised (-p loop.duration:=12.0).  Use after paper_scenario.yaml.
/**:
  ros__parameters:
    unwinder:
      initial_radius: 0.042
