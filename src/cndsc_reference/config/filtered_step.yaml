# A 0.5 step at t = 1 s through ω² / (s + ω)², ω = 2 rad/s.
reference:
  ros__parameters:
    kind: filtered_step
    amplitude: 0.5
    step_time: 1.0
    bandwidth: 2.0
