# Beyond Section 5: plant/model mismatch (the paper's Delta c_i).  The true core inertias
# are 25 % above the nominal ones, the friction 50 % above and Young's modulus 20 % above;
# controllers and observers keep the nominal values.  Use after paper_scenario.yaml.
/**:
  ros__parameters:
    plant:
      mismatch:
        inertia_scale: 1.25
        friction_scale: 1.5
        modulus_scale: 1.2
